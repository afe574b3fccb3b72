"""CasADi trajectory smoother: arrays in, a flyable Trajectory out."""
