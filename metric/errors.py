"""The one exception type the metric raises for bad user input, and its warning type."""


class MetricInputError(ValueError):
    """Bad input: a parameter file, CSV, JSON or value the user gave.

    The message names the file, the row or field and the problem, e.g.
    ``ranks.csv: row 7: subject 's3' ranks image 'D+ID' twice in set 'v1'``.
    The CLI prints it as one line and exits with status 2.
    """


class MetricWarning(UserWarning):
    """A result that is defined but deserves attention (e.g. a minimum-norm fit)."""
