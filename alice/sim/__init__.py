"""Simulation: target trajectories and noise, the rendered scene (SimCamera), the virtual PIC."""
