"""Ground-station side: studies (compare, tune, Monte Carlo, benchmarks), and later MAVLink tools."""
