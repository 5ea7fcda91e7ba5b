"""The project's exceptions: one base class, subclasses that carry their data.

Every error a user can cause ends in a :class:`CradleError`; the CLI turns it into
one line on stderr and an exit code (:attr:`CradleError.exit_code`), never a traceback.
"""

from __future__ import annotations


class CradleError(Exception):
    """Base of every error the project raises on purpose.

    ``exit_code`` is what the CLI returns for it; ``hint`` says what to do.
    """

    exit_code = 1

    def __init__(self, message: str, hint: str = ""):
        super().__init__(message)
        self.message = message
        self.hint = hint

    def one_line(self) -> str:
        """The message and the hint on one line, as the CLI prints it."""
        return f"{self.message}; {self.hint}" if self.hint else self.message

    def details(self) -> dict:
        """What a subclass carries, as plain JSON for ``--json``'s error line (beside
        ``error`` and ``exit_code``); none here."""
        return {}


class ParameterError(CradleError, ValueError):
    """A parameter value is invalid: ``name`` = ``value`` fails ``reason``."""

    exit_code = 2

    def __init__(self, name: str, value, reason: str):
        self.name = name
        self.value = value
        self.reason = reason
        super().__init__(f"invalid {name} = {value!r}: {reason}")


class ImplausibleValue(ParameterError):
    """A value outside what a bed, a patient or a limit can plausibly be: ``name`` =
    ``value`` not within ``low`` .. ``high`` (SI units), ``mistake`` the likely one named
    (a unit mistake, or "a mistyped value?")."""

    def __init__(self, name: str, value, low: float, high: float, unit: str, mistake: str,
                 reason: str):
        self.low, self.high, self.unit, self.mistake = low, high, unit, mistake
        super().__init__(name, value, reason)


class WorkspaceError(CradleError):
    """Arm ``arm`` (1 = left, 2 = right) cannot reach the sheet line.

    ``discriminant`` is the line–circle discriminant ``l^2 - dist(M, line)^2`` [m^2]
    (negative: no intersection) and ``required`` the margin it must exceed.
    """

    exit_code = 3

    def __init__(self, arm: int, discriminant: float, required: float, detail: str = ""):
        self.arm = arm
        self.discriminant = float(discriminant)
        self.required = float(required)
        side = "left" if arm == 1 else "right"
        msg = (f"arm {arm} ({side}) cannot reach the sheet segment: line-circle "
               f"discriminant {self.discriminant:.4g} m^2 < required {self.required:.4g} m^2")
        if detail:
            msg += f" ({detail})"
        super().__init__(msg, hint="move the patient towards the bed centre or change alpha")


class SolverError(CradleError):
    """A numerical solve did not converge: ``what`` failed after ``iterations``, residual ``residual``."""

    exit_code = 1

    def __init__(self, what: str, iterations: int, residual: float):
        self.what = what
        self.iterations = iterations
        self.residual = float(residual)
        super().__init__(f"{what} did not converge after {iterations} iterations "
                         f"(residual {self.residual:.3g})",
                         hint="start closer to a valid configuration")


class NoSlipLimitNotFound(CradleError):
    """No sign change of the no-slip margin was found in the searched interval."""

    exit_code = 1


class DataError(CradleError):
    """A data or plan file is missing, malformed, corrupted or of the wrong schema."""

    exit_code = 2
