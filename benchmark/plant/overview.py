"""A compact picture of the plant: the nominal steady state and the steady states at the input-box corners.

Pure functions of the parameter set, used by ``python -m benchmark plant``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.plant.economic import economic_steady_state
from benchmark.plant.parameters import INPUT_NAMES, PlantParameters
from benchmark.plant.simulator import evaluate_outputs, steady_state

# Outputs reported per point, in table order; these names are part of the public interface.
OVERVIEW_OUTPUTS = (
    "impurity_ppm",
    "dt_irc_k",
    "p_top_bar",
    "t_top_k",
    "product_mol_s",
    "p_comp_w",
    "p_liq_w",
    "p_tur_w",
    "p_net_w",
)
# Table column per value: (label, unit after scaling, scale factor, format).
_COLUMNS: dict[str, tuple[str, str, float, str]] = {
    "n_mac_mol_s": ("n_MAC", "mol/s", 1.0, "{:.2f}"),
    "xi_tur": ("xi_tur", "-", 1.0, "{:.3f}"),
    "xi_top": ("xi_top", "-", 1.0, "{:.3f}"),
    "f_drain_mol_s": ("F_drain", "mol/s", 1.0, "{:.3f}"),
    "impurity_ppm": ("impurity", "ppm", 1.0, "{:.0f}"),
    "dt_irc_k": ("dT_IRC", "K", 1.0, "{:.3f}"),
    "p_top_bar": ("P_top", "bar", 1.0, "{:.3f}"),
    "t_top_k": ("T_top", "K", 1.0, "{:.2f}"),
    "product_mol_s": ("product", "mol/s", 1.0, "{:.2f}"),
    "p_comp_w": ("P_comp", "kW", 1e-3, "{:.1f}"),
    "p_liq_w": ("P_liq", "kW", 1e-3, "{:.1f}"),
    "p_tur_w": ("P_tur", "kW", 1e-3, "{:.1f}"),
    "p_net_w": ("P_net", "kW", 1e-3, "{:.1f}"),
}


def _point(params: PlantParameters, demand: float, **column_inputs: float) -> dict:
    """Steady state for the given column inputs (default: nominal) and its outputs."""
    state, inputs = steady_state(params, demand_mol_s=demand, **column_inputs)
    return _summary(inputs, evaluate_outputs(params, state, inputs, demand))


def _summary(inputs, outputs: Mapping[str, float]) -> dict:
    return {
        "inputs": {name: float(v) for name, v in zip(INPUT_NAMES, inputs, strict=True)},
        "outputs": {name: float(outputs[name]) for name in OVERVIEW_OUTPUTS},
    }


def plant_overview(params: PlantParameters, demand_mol_s: float | None = None) -> dict:
    """Steady states at the nominal inputs and at the 8 corners of the (n_MAC, xi_tur, xi_top) box.

    Returns ``{"nominal": POINT, "economic": POINT, "corners": [POINT, ...]}`` with
    POINT = ``{"inputs": {...}, "outputs": {...}}``; inputs are keyed by ``INPUT_NAMES``, outputs by
    ``OVERVIEW_OUTPUTS``. Corners are ordered as ``itertools.product`` over
    (n_MAC lower/upper, xi_tur lower/upper, xi_top lower/upper).

    The drain is not a corner dimension: the sump holdup is an integrator, so a steady state exists only for
    the one drain that balances the sump (at the pinned holdup M_S0); any other constant drain empties or
    floods it. Every point reports the balancing drain of its steady state in ``inputs["f_drain_mol_s"]``.

    Outputs are evaluated with the product demand ``demand_mol_s`` (default ``params.demand_mol_s``, the
    nominal scenario demand of 18.24 mol/s), which sets the liquefier, hence ``p_liq_w`` and ``p_net_w``,
    wherever the product differs from demand.
    """
    demand = params.demand_mol_s if demand_mol_s is None else float(demand_mol_s)
    b = params.bounds
    corners = [
        _point(params, demand, n_mac_mol_s=n_mac, xi_tur=xi_tur, xi_top=xi_top)
        for n_mac, xi_tur, xi_top in itertools.product(b.n_mac_mol_s, b.xi_tur, b.xi_top)
    ]
    economic = economic_steady_state(params, None, demand)
    return {"nominal": _point(params, demand), "economic": {**_summary(economic.inputs, economic.outputs),
                                                            "sump_holdup_mol": economic.sump_holdup_mol},
            "corners": corners}


def _violations(outputs: Mapping[str, float]) -> str:
    """Names of the path constraints a point violates, '-' if none."""
    names = [c.name for c in PATH_CONSTRAINTS if c.output in outputs and c.violation(outputs[c.output]) > 0]
    return ",".join(names) or "-"


def format_overview(overview: Mapping) -> str:
    """Fixed-width table of an overview: nominal first, then the corners; units in the second header row.

    The last column names the path constraints a steady state violates (nothing enforces them at a corner).
    """
    points = [("nominal", overview["nominal"]), ("economic", overview["economic"])]
    points += [(f"corner {k + 1}", p) for k, p in enumerate(overview["corners"])]
    names = [*INPUT_NAMES, *OVERVIEW_OUTPUTS]
    header = ["point", *(_COLUMNS[n][0] for n in names), "violates"]
    units = ["", *(_COLUMNS[n][1] for n in names), ""]
    body = []
    for label, point in points:
        values = {**point["inputs"], **point["outputs"]}
        cells = [_COLUMNS[n][3].format(values[n] * _COLUMNS[n][2]) for n in names]
        body.append([label, *cells, _violations(point["outputs"])])
    widths = [max(len(row[i]) for row in [header, units, *body]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        numbers = (c.rjust(w) for c, w in zip(cells[1:-1], widths[1:-1], strict=True))
        return "  ".join([cells[0].ljust(widths[0]), *numbers, cells[-1]]).rstrip()

    rule = "-" * len(line(header))
    return "\n".join([line(header), line(units), rule, *(line(r) for r in body[:2]), rule,
                      *(line(r) for r in body[2:])])
