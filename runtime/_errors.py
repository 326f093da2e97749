"""The exceptions of :mod:`ddenrich.runtime`, and the input checks every public function uses.

Every error subclasses a builtin (``ValueError`` or ``TypeError``) and its message names the
argument, what was expected and what was given, so a simulator author can fix the call
without reading the source. The input checks (``as_real_array(value, name, shape)``,
``as_positive_float(value, name)``) are the project's one validation module's, imported from
:mod:`ddenrich.descriptors`.
"""

from __future__ import annotations

__all__ = [
    "NotFittedError",
    "EmptyExampleSetError",
    "SingularKernelError",
    "StaleModelError",
    "ContactError",
    "LegacyModelWarning",
]


class NotFittedError(ValueError, AttributeError):
    """A fitted attribute or a fitted model was asked for before ``fit`` (or ``ddenrich fit``)."""


class EmptyExampleSetError(ValueError):
    """Fitting was asked for without enough usable examples (status "ok" with a stamp)."""


class SingularKernelError(ValueError):
    """``Phi + lambda I`` is singular (duplicate examples with ``regularization = 0``)."""


class StaleModelError(ValueError):
    """The database's examples changed after the model was fitted; rerun ``ddenrich fit``."""


class ContactError(ValueError):
    """A contact point that is not on (or near) the bound surface."""


class LegacyModelWarning(UserWarning):
    """A stored model of format 1: folded with eq. (15) as printed and without the stability
    guard (its coefficients may be unbounded); it still works, but refit it (``ddenrich fit``)."""
