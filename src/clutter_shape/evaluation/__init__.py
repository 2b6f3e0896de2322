"""Metrics of spec section 4: segmentation AP (paper Table II), and the tables that report them."""
