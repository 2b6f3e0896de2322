# Validation of unseen instances: procedural held-out-range instances of another seed than
# the built-in set's (seed 0), so no test_procedural instance is among them.
procedural:
  train: 1
  test: 10
  seed: 1
