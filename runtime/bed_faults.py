"""Faults latched at the motor controller, refused before anything moves: a module of its
own so that the serial bed (:func:`runtime.serial_bed.execute_on_serial`) and the
commissioning commands (:mod:`runtime.commissioning`: home, jog, clear-faults, the dry run)
refuse them in one way, without importing each other."""

from __future__ import annotations

from planner.errors import CradleError


class BedRequestError(CradleError):
    """A request the bed cannot do now (a latched fault, a jog out of range): exit 3."""

    exit_code = 3


def flag_names(enum_cls, bits: int) -> list[str]:
    """The names of the flags of ``enum_cls`` (an ``IntFlag``) set in ``bits``."""
    return [str(f.name) for f in enum_cls if bits & int(f)]


def refuse_latched_faults(faults: list[str], then: str = "then try again",
                          what: str = "nothing moved") -> None:
    """A :class:`BedRequestError` (exit 3) naming ``faults`` latched at the controller, if
    any: ``cradle clear-faults`` cannot clear them (the protocol has no clearing message;
    before, the dry run's hint sent the operator there)."""
    if faults:
        raise BedRequestError(f"faults latched at the controller: {', '.join(faults)}; {what}",
                              hint="remove the cause and clear them at the controller (the "
                                   f"protocol has no clearing message); {then}")
