"""SPH shared by the ground-truth solver and the Neural SPH relaxation (kernels, density, EoS,
forces, Adami wall condition, time step, integrator, solver loop)."""
