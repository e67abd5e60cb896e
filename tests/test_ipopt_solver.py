"""Pyomo's Ipopt solver (the `ipopt` executable that scripts/install_ipopt.sh builds) solves NLPs."""

import math
import os
import sysconfig

import pytest
from pyomo.common import Executable
from pyomo.environ import (
    ConcreteModel,
    Constraint,
    Objective,
    SolverFactory,
    TerminationCondition,
    Var,
    value,
)

SETUP_HINT = "the 'ipopt' executable for Pyomo is missing or broken: run scripts/setup"


@pytest.fixture(scope="module")
def ipopt():
    # scripts/setup installs ipopt into the venv's bin dir. An activated venv has that dir on PATH;
    # running .venv/bin/python directly does not, so put it there as activation would.
    bindir = sysconfig.get_path("scripts")
    old_path = os.environ.get("PATH", "")
    if bindir not in old_path.split(os.pathsep):
        os.environ["PATH"] = bindir + os.pathsep + old_path
    Executable("ipopt").rehash()
    try:
        yield SolverFactory("ipopt")
    finally:
        os.environ["PATH"] = old_path
        Executable("ipopt").rehash()


def _solve(solver, model):
    # A missing solver fails (not skips): scripts/setup always installs it.
    assert solver.available(exception_flag=False), SETUP_HINT
    result = solver.solve(model, tee=False, options={"tol": 1e-10})
    assert result.solver.termination_condition == TerminationCondition.optimal, str(result.solver)
    return result


def test_rosenbrock(ipopt):
    m = ConcreteModel()
    m.x = Var(initialize=-1.2)
    m.y = Var(initialize=1.0)
    m.obj = Objective(expr=(1 - m.x) ** 2 + 100 * (m.y - m.x**2) ** 2)
    _solve(ipopt, m)
    assert value(m.x) == pytest.approx(1.0, abs=1e-6)
    assert value(m.y) == pytest.approx(1.0, abs=1e-6)
    assert value(m.obj) == pytest.approx(0.0, abs=1e-6)


def test_constrained_projection_onto_disc(ipopt):
    # Closest point of the unit disc to (1, 2): (1, 2)/sqrt(5), distance^2 = (sqrt(5) - 1)^2.
    m = ConcreteModel()
    m.x = Var(initialize=0.0)
    m.y = Var(initialize=0.0)
    m.obj = Objective(expr=(m.x - 1) ** 2 + (m.y - 2) ** 2)
    m.disc = Constraint(expr=m.x**2 + m.y**2 <= 1)
    _solve(ipopt, m)
    s5 = math.sqrt(5)
    assert value(m.x) == pytest.approx(1 / s5, abs=1e-6)
    assert value(m.y) == pytest.approx(2 / s5, abs=1e-6)
    assert value(m.obj) == pytest.approx((s5 - 1) ** 2, abs=1e-6)
