"""The project's exception tree: one root, three branches.

``MyoSeekError`` is the root of every exception MyoSeek raises on purpose. Its branches say what
went wrong, so an edge (the HTTP layer, the CLI, the RT process) can answer without knowing each
module's classes:

* :class:`InputError` — a value the user or a client gave is not accepted (a field, a weight, a
  protocol file). The message names the field and what is accepted. HTTP 422, CLI exit 2.
* :class:`ConfigurationError` — the system's own configuration is inconsistent or unusable (a rig
  file, a subject profile, settings, a filter design). HTTP 409/500 by context, CLI exit 2.
* :class:`DeviceError` — a device (robot, amplifier, simulated rig) failed or answered wrongly
  at run time. HTTP 503, CLI exit 1.

Module classes keep their historical built-in base as a second base (``ValueError`` for bad
values, ``RuntimeError`` for run-time failures), so ``except ValueError`` callers keep working.
"""

from __future__ import annotations


class MyoSeekError(Exception):
    """Root of every exception MyoSeek raises on purpose."""


class InputError(MyoSeekError):
    """A value given by a user or client is not accepted; the message names it."""


class ConfigurationError(MyoSeekError):
    """The configuration of the system (files, settings, models) is inconsistent or unusable."""


class DeviceError(MyoSeekError):
    """A device failed or answered wrongly at run time."""


__all__ = ["ConfigurationError", "DeviceError", "InputError", "MyoSeekError"]
