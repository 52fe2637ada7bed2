# A pilot on the Housekeep kitchen (real objects and receptacles from the Housekeep rankings, 2 places each):
# BLR-HAC pretrained on the people built from the annotations, and the Linear learner from scratch.
# python recipes/serve.py study=studies/housekeep-kitchen-pilot.yaml db=housekeep-kitchen-pilot.sqlite
# (paths are relative to this file; train the checkpoint first:
#  python recipes/pretrain.py env=housekeep_kitchen model.backbone=transformer model.head=prior scale=quick \
#      out_dir=results/housekeep_kitchen-quick-seed0/models/transformer-prior)
name: housekeep-kitchen-pilot
env: housekeep_kitchen
conditions:
  - name: blrhac
    method: blrhac
    checkpoint: ../results/housekeep_kitchen-quick-seed0/models/transformer-prior/best.pt
  - name: linear
    method: linear
assignment: within          # every participant meets both conditions, in counterbalanced orders
episodes: 5                 # scored episodes per condition
practice_episodes: 1        # a session of its own first, with the participant's first condition; never analysed
racks: drawn
consent: |
  This study is about a computer assistant that learns where you like to put things away in a kitchen. You will
  tidy a few sets of objects with its help; it takes about 15 minutes. We record your clicks and their times, and
  your answers at the end, under the participant id you were given; nothing else about you. You may stop at any
  time, and ask the researcher to delete your data. Do you agree to take part?
instructions: |
  Click an object on the rack: the assistant suggests where it goes. Accept the suggestion (Enter) if that is
  where you want it, or click the place where you want it instead. Each place holds two objects. The assistant
  learns from what you do. The first round is practice.
questionnaire:
  - {id: helpful, text: "The assistant was helpful.", kind: likert, points: 7}
  - {id: learned, text: "The assistant learned where I like things to go.", kind: likert, points: 7}
  - {id: comments, text: "Anything else you would like to tell us?", kind: text}
completion_code: HOUSEKEEP-KITCHEN-7C21
