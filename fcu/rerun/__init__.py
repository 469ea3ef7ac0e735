"""Live Rerun telemetry of the autopilot, and recordings to replay: ``--rerun off | save:FILE | connect:URL | serve``.

Along its seams:

- :mod:`fcu.rerun.spec`      the ``--rerun`` flag, URLs, the application id (standard library only)
- :mod:`fcu.rerun.viewer`    ``serve``'s web viewer (the ``rerun`` CLI on 127.0.0.1, its own process group,
                             its config, data, cache and analytics state in a private directory)
- :mod:`fcu.rerun.ring`      the preallocated sample ring between the loop and the flusher
- :mod:`fcu.rerun.recorder`  the autopilot side: the tick's telemetry into the ring, the flusher thread,
                             starting the sink process (no Rerun import in the autopilot)
- :mod:`fcu.rerun.pipe`      what goes from the recorder to the sink
- :mod:`fcu.rerun.sink`      the sink process (``python -m fcu.rerun.sink``): ``send_columns`` per batch
- :mod:`fcu.rerun.layout`    entity paths, colours, series and the blueprint, shared with the in-process
                             studies' recordings (``gcs_tools.studies.recording``)

Per vehicle ``vehicle/<instance>/`` on the ``sim_time`` timeline (vehicle time); several vehicles share
one recording when every autopilot uses the same recording id (``sitl`` passes one), and each sends
the same blueprint naming all of them.
"""
