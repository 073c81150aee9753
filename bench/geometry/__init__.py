"""A dataset's geometry, below the learned simulator, the relaxation, the metrics and the renders:
the box in physical and dx units (`box`) and the 3 dx neighbour lists of the dx frame (`dx_lists`)."""
