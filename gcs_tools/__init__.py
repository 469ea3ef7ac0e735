"""The ground-station side, on top of everything: ``client`` (MAVLink ground station), ``sitl`` (emulators to
test against), ``studies`` (the control laws in-process), ``bench`` (figures); ``demo`` is the main job."""
