import math

import pytest

from quadsim.params import PARAMETER_SETS, ChardonnayParams, PlanarParams, get_params


def test_frozen_sets_match_design():
    p = get_params("ilqr2022")
    assert (p.mass, p.inertia, p.arm, p.gravity, p.dt, p.u_min, p.u_max) == (0.6, 0.15, 0.2, 9.81, 0.01, 0, 10)
    p = get_params("sqp2024")
    assert (p.mass, p.inertia, p.arm, p.gravity, p.dt, p.u_min, p.u_max) == (0.5, 0.1, 0.15, 9.81, 0.04, 0, 10)
    c = get_params("chardonnay2021")
    assert (c.md, c.mc, c.l, c.ld, c.J, c.CD, c.g, c.dt, c.u_min, c.u_max) == (1, 1, 1, 1, 1, 0.01, 10, 0.02, 0, 80)
    with pytest.raises(Exception):
        p.mass = 1.0  # frozen


@pytest.mark.parametrize("field", ["mass", "inertia", "arm", "dt", "gravity"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_planar_rejects_bad_values_naming_the_field(field, bad):
    kw = dict(mass=0.6, inertia=0.15, arm=0.2)
    kw[field] = bad
    with pytest.raises(ValueError, match=field):
        PlanarParams(**kw)


def test_thrust_range_must_be_ordered_and_finite():
    with pytest.raises(ValueError, match="u_min must be < u_max"):
        PlanarParams(mass=1, inertia=1, arm=1, u_min=5, u_max=5)
    with pytest.raises(ValueError, match="u_max"):
        PlanarParams(mass=1, inertia=1, arm=1, u_max=math.inf)
    with pytest.raises(ValueError, match="mc"):
        ChardonnayParams(mc=0)
    with pytest.raises(ValueError, match="CD"):
        ChardonnayParams(CD=-0.1)


def test_unknown_set_and_replace():
    with pytest.raises(ValueError, match="ilqr2022"):
        get_params("nope")
    p = PARAMETER_SETS["ilqr2022"].replace(mass=1.0)
    assert p.mass == 1.0 and p.inertia == 0.15
    with pytest.raises(ValueError, match="unknown parameter"):
        p.replace(weight=2)
