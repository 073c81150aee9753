"""Particle tags, as LagrangeBench numbers them (the HDF5 `particle_type` arrays).

Their own module because the solver (bench.sph), the scenes, the features and the metrics all
need them and none of those should import another just for five integers."""

PAD, FLUID, SOLID_WALL, MOVING_WALL, RIGID_BODY = -1, 0, 1, 2, 3
KINEMATIC_TYPES = (PAD, SOLID_WALL, MOVING_WALL)  # motion prescribed: the model's output is not used
