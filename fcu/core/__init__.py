"""Pure flight-controller algorithms: no clocks, no I/O."""
