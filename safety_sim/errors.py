"""The one family of exceptions safety_sim raises for bad input or unavailable resources."""


class SafetySimError(Exception):
    """Base class: a message meant for the user, printed as one line by the CLI."""


class ScenarioError(SafetySimError):
    """Invalid scenario file or CLI argument; the message names the field and what is allowed."""


class ResourceError(SafetySimError):
    """A model or asset cannot be obtained (e.g. Menagerie offline without MENAGERIE_ROOT)."""
