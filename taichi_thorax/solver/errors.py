"""The solver's error types, in a module of their own so that kernels can raise them without
importing the driver (`explicit.py` imports the kernels).

A kernel that finds a non-finite or runaway value raises `BlowUp` with the nodes it saw; the
driver (`Solver.advance`) turns it into the one `InstabilityError` report that every blow-up
gets, whichever kernel noticed it first: step, time, step size, the tet or node and its part,
and the `dt_s` hint (`Solver.instability`).
"""

from __future__ import annotations

from ..errors import ThoraxError


class InstabilityError(ThoraxError, RuntimeError):
    """The run blew up. The message names the step, time, element or node, its part and a hint;
    the same facts are attributes for callers that format their own report:

    step: int, the step being computed; time_s: float [s] at its start; dt_s: float [s];
    tet: int | None and node: int | None, the element or node found first (numbered as in the
    solver's model); part: str | None, the part of that tet or node; cause: str, what was found.
    """

    def __init__(self, message: str, *, step: int | None = None, time_s: float | None = None,
                 dt_s: float | None = None, tet: int | None = None, node: int | None = None,
                 part: str | None = None, cause: str = ""):
        super().__init__(message)
        self.step, self.time_s, self.dt_s = step, time_s, dt_s
        self.tet, self.node, self.part, self.cause = tet, node, part, cause


class BlowUp(RuntimeError):
    """A kernel saw non-finite or runaway values before the solver's periodic check did.

    nodes: the node ids involved (the driver reports the worst of them, or whatever its own
    checks find first); what: a short description for the report."""

    def __init__(self, what: str, nodes=()):
        self.what = str(what)
        self.nodes = [int(n) for n in nodes]
        super().__init__(self.what)
