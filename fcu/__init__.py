"""Flight-controller emulator: pure cores and the thin processes around them."""
