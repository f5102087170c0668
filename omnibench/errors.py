"""The exception type the CLI turns into a clear one-line error (no traceback wall), and the
warning category of fixable faults in the inputs of an evaluation."""


class OmnibenchError(Exception):
    """A user-facing error: bad input, a missing dependency or file. The message names the file
    (or setting) and the problem, and how to fix it where known."""


class InputError(OmnibenchError, ValueError):
    """Bad input data: a malformed file, wrong shape, NaN values, unknown format."""


class DependencyError(OmnibenchError, ImportError):
    """An optional dependency, system library, checkout or weight file is missing."""


class FileOperationError(OmnibenchError):
    """An operating-system error on one path (disk full, read-only file system, permission, a file where
    a folder is expected, ...): ``path``, ``operation`` (e.g. ``write``, ``create folder``) and the OS
    ``errno``. The CLI prints it as one line and exits 1."""

    def __init__(self, path, operation: str, error: OSError):
        import errno as _errno
        import os as _os

        self.path = str(path)
        self.operation = operation
        self.errno = error.errno
        code = _errno.errorcode.get(error.errno or 0, "")
        reason = error.strerror or (_os.strerror(error.errno) if error.errno else str(error))
        super().__init__(f"cannot {operation} {self.path}: {reason}" + (f" ({code})" if code else ""))


class PredictionWarning(UserWarning):
    """A prediction had values treated as "not predicted" (NaN, inf, negative) or another fixable fault."""
