"""The one base class of the errors a user can fix: a bad config, file, dataset, checkpoint or out_dir.

Every validation error of the package derives from :class:`ConfigError` (a ``ValueError``) and names the
field or file first, then what was expected, so the recipes can print it as one line
(``error: <field>: <what was expected>``) while real crashes keep their tracebacks.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """Input the user can fix; the message starts with the field or file and says what was expected."""


class OutDirError(ConfigError, FileExistsError):
    """An out_dir is held by another run, holds another config's results, or is not a directory."""
