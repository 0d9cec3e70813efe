"""The files pic reads and writes: safe output folders and files (``outputs``), EXR and PNG
images with their exposure and tone mapping (``imageio``)."""
