"""In-process studies of the control laws: the closed loop, metrics, compare, tune, Monte Carlo, plots, recordings."""
