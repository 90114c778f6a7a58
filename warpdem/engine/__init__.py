"""The engine: model, builder, solver, bodies, clumps, particles, sensors, watchdog, checkpoint, accounting, materials, contact model and time step (imports only kernels, geometry and errors)."""
