"""The desktop viewer behind `pic view` (docs/viewer.md; its place among the rooms:
docs/design.md, section 8).

* :mod:`.window` - the frame loop: poll events, read the input from imgui, draw the panels,
  hand the actions to the controller, upload the snapshot, composite, swap;
* :mod:`.platform` - the glfw window with its OpenGL and imgui contexts, set up and torn
  down, and the X error handling that notices a window destroyed from outside;
* :mod:`.controller` - plain Python: the scene and the session (loading, switching,
  starting and restarting the tracer), the panels' actions and the frame's keys and mouse
  turned into camera and session changes, the recording, the screenshots' paths;
* :mod:`.camera` - the fly and orbit cameras (pure math: WASD/Q/E, mouse look or orbit, scroll
  speed or dolly);
* :mod:`.ground` - the ground plane under a bare model;
* :mod:`.worker` - the loader thread for the slow jobs, and their progress;
* :mod:`.warm` - the helper process that compiles the kernels on a first run;
* :mod:`.pie` - the allocation pie chart (slice geometry, drawing with implot, measuring a
  screenshot's slices);
* :mod:`.ui` - the layout and the imgui panels: functions that take the UI state and the
  latest snapshot and return actions (no GL drawing in them);
* :mod:`.screenshot` and :mod:`.record` - the files a viewer writes (window PNG, component
  EXRs, per-frame CSV);
* :mod:`.composite` - the composite of the component images (display weights, exposure, tone
  map, sRGB) in one shader, shared with `pic bench`, and its numpy twin.

Only :mod:`.platform` and :mod:`.window` use glfw, and only they and :mod:`.composite`
moderngl (when they draw); the other modules are importable (and testable) without a display.
"""
