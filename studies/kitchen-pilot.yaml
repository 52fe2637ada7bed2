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
    ask_epsilon: 0.1              # serve.py prints the asking rate its calibration expects; it refuses one that never asks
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
completion_code: KITCHEN-PILOT-7F3A   # the study's code (Prolific's way), or per_participant: a code of its own each
platform:                   # Prolific opens the link as /?PROLIFIC_PID=...&STUDY_ID=...&SESSION_ID=...
  id_parameter: PROLIFIC_PID          # the participant id (default: participant; MTurk: workerId)
  parameters: [STUDY_ID, SESSION_ID]  # stored with the participant (MTurk: [assignmentId, hitId])
  completion_url: "https://app.prolific.com/submissions/complete?cc={code}"   # where they go at the end
abandoned_after_minutes: 60 # no step for an hour: their place in the balancing goes to the next participant
show_accuracy: true         # the page shows the assistant's accuracy after each episode (false: never)
calibration:                # the simulated people the asking condition's threshold is calibrated on, over the
  person: {pick: uniform}   # study's 5 episodes per condition: participants pick objects in their own order, not
                            # the preset's best-first (greedy), and the agent errs more with them
