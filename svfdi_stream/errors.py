"""The package's errors: one root, subclasses that also inherit the matching built-in.

Every error carries what it is about (a file, a topic, a field) so the CLI can print one line that names it.
"""

from __future__ import annotations


class SvfdiError(Exception):
    """Root of every error raised on purpose by svfdi-stream.

    Parameters
    ----------
    message : str
        What went wrong, in one line.
    file, topic, field : str, optional
        What the error is about; included in ``str(err)`` so one line says it all.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        topic: str | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.file = None if file is None else str(file)
        self.topic = topic
        self.field = field
        super().__init__(message)

    def __str__(self) -> str:
        where = []
        if self.file:
            where.append(self.file)
        if self.topic:
            where.append(f"topic {self.topic}")
        if self.field:
            where.append(f"field {self.field}")
        prefix = ": ".join(where)
        text = self.message.replace("\n", " ")
        return f"{prefix}: {text}" if prefix else text


class ConfigError(SvfdiError, ValueError):
    """A constructor argument or option that cannot work (shape, range, combination)."""


class PlantError(SvfdiError, ValueError):
    """A plant description (preset name or TOML file) that does not describe a valid plant."""


class DataError(SvfdiError, ValueError):
    """Sample data that cannot be processed: too short, NaN where none is allowed, wrong shape."""


class RecordingError(SvfdiError, ValueError):
    """An MCAP recording that cannot be read or does not hold what is asked for."""


class SignatureError(SvfdiError, ValueError):
    """A signature file that is not ours, is of a newer version, or does not fit the data."""
