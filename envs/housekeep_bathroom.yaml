# Housekeep bathroom: real people's rankings (Kant et al., ECCV 2022; MIT, see blrhac_rl/_data/housekeep-LICENSE.txt),
# yashkant/housekeep@ff57c791412e cos_eor/scripts/orm/amt_data/data.npy (sha256 40d083e88eaf4d2e...).
# Written by scripts/housekeep_presets.py; do not edit: rerun it. The rule: every receptacle of the room;
# the 12 objects every annotator places somewhere in the room, with >= 2 minority annotations, for which
# the room is most plausible against the other rooms; 8 objects per episode (with replacement); capacity
# 2 per receptacle; the person takes a random object to their best free place (docs/housekeep.md).
name: housekeep_bathroom
num_objects: 12
num_locations: 9
num_instances: 8
capacity: 2
replacement: true
object_names:
- soap_dispenser
- cup
- sponge
- bath_sheet
- toothbrush_holder
- box
- canister
- electric_toothbrush
- easter_basket
- lipstick
- hair_color
- face_moisturizer
location_names:
- bathtub
- bottom_cabinet
- carpet
- counter
- shelf
- sink
- table
- toilet
- top_cabinet
population:
  kind: housekeep
  room: bathroom
  train: 1000
  eval: 100
  test: 100
  test_far: 100
  eval_annotations: 1
  test_annotations: 2
  far_annotations: 2
person:
  pick: uniform
  temperature: 0.0
