"""The interactive core behind `pic view` and `pic bench`: the progressive session (``session``:
its thread, commands and snapshots), the planning and tracing of one frame
(``frame_controller``), what samples cost (``cost_model``), the films (``progressive``), the
importance models (``importance``), each component's convergence on the displayed image
(``noise``) and the allocation of a frame's time (``allocation``). No GL and no command-line
parsing here."""
