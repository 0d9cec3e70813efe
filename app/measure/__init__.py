"""Measurements: error against run time per allocation policy (``bench``, `pic bench`),
paths/s per component and against Mitsuba 3 (``speed``, ``mitsuba_scene``), and this tree's
tracer against a git revision's (``speed_baseline``, `pic speed --baseline`)."""
