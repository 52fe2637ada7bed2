# Housekeep living_room: real people's rankings (Kant et al., ECCV 2022; MIT, see blrhac_rl/_data/housekeep-LICENSE.txt),
# yashkant/housekeep@ff57c791412e cos_eor/scripts/orm/amt_data/data.npy (sha256 40d083e88eaf4d2e...).
# Written by scripts/housekeep_presets.py; do not edit: rerun it. The rule: every receptacle of the room;
# the 12 objects every annotator places somewhere in the room, with >= 2 minority annotations, for which
# the room is most plausible against the other rooms; 8 objects per episode (with replacement); capacity
# 2 per receptacle; the person takes a random object to their best free place (docs/housekeep.md).
name: housekeep_living_room
num_objects: 12
num_locations: 14
num_instances: 8
capacity: 2
replacement: true
object_names:
- fitness_tracker_wristband
- action_figure
- mouse_pad
- pillow
- mug
- plum
- foam_brick
- chocolate_milk_pods
- toy_animal
- phone_stand
- clock
- diaper_pack
location_names:
- bottom_cabinet
- carpet
- chair
- chest
- coffee_table
- console_table
- loudspeaker
- office_chair
- shelf
- sofa
- sofa_chair
- speaker_system
- stool
- table
population:
  kind: housekeep
  room: living_room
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
