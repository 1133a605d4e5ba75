"""Exceptions that the command line turns into clear messages and exit codes."""


class SceneError(Exception):
    """A scene (or its overrides) is invalid; carries every problem found.

    problems: list of "key.path: what is wrong (value ..., allowed ...)".
    Exit code 2.
    """

    def __init__(self, problems, source=None):
        self.problems = list(problems)
        self.source = source
        head = f"invalid scene {source}" if source else "invalid scene"
        super().__init__(head + ":\n" + "\n".join(f"  - {p}" for p in self.problems))


class RunFailure(Exception):
    """A run stopped on a guard (NaN, overlap, escape, slot overflow, ...). Exit code 3."""


class UsageError(Exception):
    """The command line asks for something impossible (existing run, missing file). Exit code 2."""


class Interrupted(Exception):
    """Ctrl-C (SIGINT) or SIGTERM stopped a run at a safe point; its checkpoint is written and
    it resumes. Exit code 128 + the signal's number: 130 for SIGINT, 143 for SIGTERM.

    signum: the signal that stopped it."""

    def __init__(self, message: str = "", signum: int = 2):
        super().__init__(message)
        self.signum = int(signum)


class Terminated(KeyboardInterrupt):
    """SIGTERM before stepping began (loading, compiling, preparing a bed) or in a sweep parent:
    handled where KeyboardInterrupt is (the same clean-up), exit code 143 (128 + 15)."""


class OutputError(RunFailure):
    """Writing the run's output failed (no space left, a write error): the run stops, the
    previous complete run file and its checkpoint are kept. Exit code 3."""
