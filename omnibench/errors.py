"""The exception type the CLI turns into a clear one-line error (no traceback wall), and the
warning category of fixable faults in the inputs of an evaluation."""


class OmnibenchError(Exception):
    """A user-facing error: bad input, a missing dependency or file. The message names the file
    (or setting) and the problem, and how to fix it where known."""


class InputError(OmnibenchError, ValueError):
    """Bad input data: a malformed file, wrong shape, NaN values, unknown format."""


class DependencyError(OmnibenchError, ImportError):
    """An optional dependency, system library, checkout or weight file is missing."""


class PredictionWarning(UserWarning):
    """A prediction had values treated as "not predicted" (NaN, inf, negative) or another fixable fault."""
