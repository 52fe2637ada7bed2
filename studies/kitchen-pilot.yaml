# An example study on the kitchen: BLR-HAC, the Linear learner, and BLR-HAC with a posterior that asks when unsure.
# python recipes/serve.py study=studies/kitchen-pilot.yaml db=kitchen-pilot.sqlite
# (paths are relative to this file; train the checkpoint first: python recipes/pretrain.py env=kitchen scale=quick)
name: kitchen-pilot
env: kitchen
conditions:
  - name: blrhac
    method: blrhac
    checkpoint: ../results/kitchen-quick-seed0/models/transformer-prior/best.pt
  - name: linear
    method: linear
  - name: bayes_asks              # asks where an object goes when unsure, for at most 10% wrong placements
    method: blrhac_bayes
    checkpoint: ../results/kitchen-quick-seed0/models/transformer-prior/best.pt
    bayes_precision: 0.3          # the prior precision the adaptation study chose on eval (precision_sweep.csv)
    ask_epsilon: 0.1
assignment: within          # every participant meets every condition, in counterbalanced orders (between: one each)
episodes: 5                 # scored episodes per condition
practice_episodes: 1        # a session of its own first, with the participant's first condition; never analysed
racks: drawn                # or a list of racks, e.g. [[mug, glass, plate, bowl, pan, pot, ladle, kettle], ...]
consent: |
  This study is about a computer assistant that learns where you like to put kitchen things. You will put away
  a few sets of objects with its help; it takes about 15 minutes. We record your clicks and their times, and
  your answers at the end, under the participant id you were given; nothing else about you. You may stop at any
  time, and ask the researcher to delete your data. Do you agree to take part?
instructions: |
  Click an object on the rack: the assistant suggests where it goes. Accept the suggestion (Enter) if that is
  where you want it, or click the free spot where you want it instead. The assistant learns from what you do.
  The first round is practice.
questionnaire:
  - {id: helpful, text: "The assistant was helpful.", kind: likert, points: 7}
  - {id: learned, text: "The assistant learned where I like things to go.", kind: likert, points: 7}
  - {id: comments, text: "Anything else you would like to tell us?", kind: text}
completion_code: KITCHEN-PILOT-7F3A
