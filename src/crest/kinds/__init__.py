"""Robot kinds: one module per ``[dataset] kind`` (:mod:`.rod_image`, :mod:`.tendon_tracker`,
:mod:`.pcr`), each declaring a :class:`RobotKind` -- its config parser, shape source,
estimator, simulator, calibration, report figures and ``crest run`` plan.

A new kind: a parser in :mod:`crest.schemas` (registered in ``KIND_PARSERS``), its stage
modules in :mod:`crest.pipeline`, a module here declaring its ``KIND``, and one line in
:data:`KINDS`.
"""

from __future__ import annotations

from ..schemas import CrestInputError
from . import pcr, rod_image, tendon_tracker
from ._registry import RobotKind, Stage

#: every kind crest knows, by name, in the order crest lists them
KINDS: dict[str, RobotKind] = {k.name: k for k in (rod_image.KIND, tendon_tracker.KIND, pcr.KIND)}


def get_kind(name: str) -> RobotKind:
    """The :class:`RobotKind` named ``name``; :class:`~crest.schemas.CrestInputError` for an unknown one."""
    try:
        return KINDS[name]
    except (KeyError, TypeError):
        raise CrestInputError(None, f"unknown robot kind {name!r} (kinds: {', '.join(KINDS)})", field="[dataset] kind") from None


def kinds_with(part: str) -> list[str]:
    """Names of the kinds that have ``part`` (a :class:`RobotKind` field, e.g. ``"estimate"``)."""
    return [k.name for k in KINDS.values() if getattr(k, part) is not None]


__all__ = ["KINDS", "RobotKind", "Stage", "get_kind", "kinds_with"]
