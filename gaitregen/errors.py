"""Exception hierarchy: every error the package raises on purpose derives from GaitregenError."""


class GaitregenError(Exception):
    """Base class of all gaitregen errors."""


class ScenarioError(GaitregenError):
    """A scenario file or a --set override is malformed.

    The message is one line naming the file, the key and the problem, e.g.
    ``experiments/walk.toml: gait.step_time: must be > 0, got -1.0``.
    """

    def __init__(self, file: str, key: str, problem: str):
        self.file = file
        self.key = key
        self.problem = problem
        super().__init__(f"{file}: {key}: {problem}" if key else f"{file}: {problem}")


class ModelError(GaitregenError):
    """The robot model is missing something the stack needs (a named joint, site, sensor)."""


class IKError(GaitregenError):
    """A pose is out of the leg's reach."""
