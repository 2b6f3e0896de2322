"""Shape estimation: category templates deformed by box-cage scale (alpha) and surface (eps)
parameters that a 3D graph-convolution network regresses from an instance's observed points
(see docs/shape-estimation.md)."""
