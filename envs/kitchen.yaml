# A kitchen: 12 item types put away into 8 cupboard slots (O != L), 8 items per episode.
name: kitchen
num_objects: 12
num_locations: 8
num_instances: null
replacement: true
object_names: [plate, bowl, mug, glass, pan, pot, cutting_board, colander, spatula, ladle, tupperware, kettle]
location_names: [top_left, top_middle, top_right, middle_left, middle_right, bottom_left, bottom_right, drawer]
# where each slot is drawn on the assistant's page, [row, column] (display only)
location_positions: [[0, 0], [0, 1], [0, 2], [1, 0], [1, 2], [2, 0], [2, 2], [3, 1]]
population:
  num_modes: 5
  sigma: 0.25
  train: 1000
  eval: 100
  test: 100
  test_far: 100
person:
  pick: greedy
  temperature: 0.0
