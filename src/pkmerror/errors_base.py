"""Exception types shared by every module."""


class PkmError(Exception):
    """Base class of pkmerror's own errors."""


class PresetError(PkmError, ValueError):
    """A preset, override or tolerance file is invalid.

    The message is one line that names the field and what is allowed; the CLI prints it and
    exits with status 2.
    """


class InputError(PkmError, ValueError):
    """Bad user input other than a preset (poses, options, files); one-line message, exit 2."""
