"""The project's own exception types.

Every error a user can cause (bad manifest, missing file, unknown hand, corrupt
input) is raised as one of these, with a message that names the entry, the
field or file, and what would be valid.
"""

from __future__ import annotations


class PkdaError(Exception):
    """Base class of every error pkda-datagen raises on purpose."""


class ManifestError(PkdaError):
    """The manifest is malformed: names the entry and field at fault."""


class DemonstrationError(PkdaError):
    """A Demonstration record or its file is invalid: names the field."""


class SourceError(PkdaError):
    """An input source could not be read: names the entry and file."""


class HandError(PkdaError):
    """A hand description is invalid: names the hand file and the key."""


class SimulationError(PkdaError):
    """A simulation diverged (NaN, exploding velocities) or could not start."""


class ExportError(PkdaError):
    """Writing a dataset or a recording failed."""
