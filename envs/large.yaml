# Surface-rearrangement preset "large" (paper Sec. "Environments for Surface Rearrangement").
name: large
num_objects: 25          # O: object types
num_locations: 25        # L: locations, capacity 1 each
num_instances: null      # N: objects per episode (null = L)
replacement: true        # draw the N instances from the O types with replacement
population:
  num_modes: 5           # M mode centres, uniform in [-1, 1]^{O x L}; the farthest is held out
  sigma: 0.25            # spread of individuals around their mode
  train: 1000            # preferences per split
  eval: 100
  test: 100
  test_far: 100
person:
  pick: greedy           # greedy: best (instance, vacant location) pair; uniform: random instance, best location
  temperature: 0.0       # 0 = argmax person; > 0 = Boltzmann-rational person
