"""The desktop viewer behind `pic view` (DESIGN.md section 1).

* :mod:`.camera` - the fly and orbit cameras (pure math: WASD/Q/E, mouse look or orbit, scroll
  speed or dolly);
* :mod:`.ground` - the ground plane under a bare model;
* :mod:`.warm` - the helper process that compiles the kernels on a first run;
* :mod:`.pie` - the allocation pie chart (slice geometry, drawing with implot, measuring a
  screenshot's slices);
* :mod:`.ui` - the layout and the imgui panels: functions that take the UI state and the
  latest snapshot and return actions (no GL drawing in them);
* :mod:`.screenshot` and :mod:`.record` - the files a viewer writes (window PNG, component
  EXRs, per-frame CSV);
* :mod:`.composite` - the composite of the component images (display weights, exposure, tone
  map, sRGB) in one shader, shared with `pic bench`, and its numpy twin;
* :mod:`.window` - the glfw window, the moderngl context, the frame loop, and the session
  that traces in its background thread.

Only :mod:`.window` imports glfw, and only it and :mod:`.composite` import moderngl (when they
draw); the other modules are importable (and testable) without a display.
"""
