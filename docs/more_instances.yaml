# More training instances for the point refiner (`train segmentation --refine-also data_more`,
# docs/protocol.md): 200 per category from the training ranges, drawn with seed 11 (the
# built-in set uses seed 0, the unseen-validation set seed 1). A training split draws
# training instances only; the one held-out instance per category is listed, never used.
name: procedural-extra
procedural:
  train: 200
  test: 1
  seed: 11
