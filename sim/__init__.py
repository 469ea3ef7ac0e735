"""The simulated vehicle: the paper's nonlinear quadrotor (Eq. 1-7, 11, 12), ground, disturbances."""
