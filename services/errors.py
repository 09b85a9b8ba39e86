"""The exceptions Abstand raises on purpose.

Every error a user can cause (a bad file, a bad preset) is an :class:`AbstandInputError`;
the CLI maps it to exit code 2 and the service to HTTP 422, never retrying it.
"""


class AbstandError(Exception):
    """Base class of every error Abstand raises deliberately."""


class AbstandInputError(AbstandError):
    """Bad input from the user: fixing the input, not retrying, is the remedy."""


class MeshError(AbstandInputError):
    """A file that cannot be used as a surface (empty, not a mesh, NaN, too big, ...).

    The message always names the file and the problem.
    """

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class PresetError(AbstandInputError):
    """A preset that does not validate. ``errors`` lists ``{"loc": "a.b", "msg": ...}``."""

    def __init__(self, message: str, errors: list[dict] | None = None):
        self.errors = errors or []
        super().__init__(message)
