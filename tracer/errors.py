"""The one exception type the tracer raises for bad user input."""


class SceneError(ValueError):
    """Bad input: a scene file, mesh, material or parameter the user gave.

    The message names the file and the field, e.g.
    ``assets/cornell.toml: materials.white.rho_d: negative value -0.1``.
    The CLI prints it as one line and exits with status 2.
    """
