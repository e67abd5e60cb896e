"""Builds a run's report: a notebook generated with nbformat, executed headless, exported to HTML.

`build_report` writes into ``reports/out/<run>/`` (or ``out_dir``): ``report.ipynb`` (executed, with outputs),
``report.html`` (self-contained: figures are embedded PNGs, no network needed to see them) and every figure as
``fig_<name>.png``. The notebook is thin: its code cells load the store (`reports.data`) and show the items
of the section functions (`reports.capture`, `reports.sections`, `reports.seed_claims`).

The kernel always runs this interpreter (`sys.executable`), whatever ``python3`` kernelspec Jupyter would find
on the machine (a user-level one may point at another Python without the suite installed): the kernel manager
is given a spec built here, so nothing has to be installed or registered, and the notebook still names the
standard ``python3`` kernel for anyone who opens it in Jupyter later.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from jupyter_client.kernelspec import KernelSpec, KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError
from nbconvert import HTMLExporter
from nbconvert.preprocessors import TagRemovePreprocessor
from traitlets import default

from reports.display import md_code

PROJECT_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = Path(__file__).resolve().parent / "out"
KERNEL_NAME = "python3"
EXECUTION_TIMEOUT_S = 600
HTML_TEMPLATE = "lab"  # renders cleanly offline; only MathJax/require come from a CDN (unused by this report)
HIDE_INPUT_TAG = "hide_input"  # code of these cells is left out of the HTML (the .ipynb keeps it)

INTRO = """\
Demand-response scheduling of a nitrogen air separation unit: every controller plays the same plant on the
same price days and is scored by the same code. The report leads with *capture*: the share of the
perfect-information saving (eNMPC knowing the day's prices, 100 %) over the economic steady state (0 %) that a
controller realises. Generated from the result store by `python -m benchmark report`."""

# (heading, explanation, the call of the section's code cell: a function of reports.capture, .sections or .seed_claims)
SECTIONS = (
    (
        "1. Capture of the perfect-information saving",
        """\
Per controller, per market and day type, and per day. Statistics are taken across days (the unit of
evidence): each day's seeds are averaged first, then the interquartile mean (IQM) across days, with a stratified
bootstrap 95 % confidence interval over days and seeds when at least 10 days have a value. Capture is defined
only on days with an opportunity, where the bound saves a meaningful amount; savings are against the economic
steady state, as a share of its energy valued at the day's mean |price|.""",
        "capture.capture_section(data)",
    ),
    (
        "2. Learning curves of the RL agents",
        """\
Validation capture against training steps: on ten held-out days of the training period, the share of the eNMPC
bound's saving over the economic steady state the policy realised (0 % = the steady state, 100 % = the bound),
pooled over the days. Thin lines are single seeds, the thick line is the interquartile mean (IQM) across seeds
with its 95 % bootstrap band, stars the shipped checkpoints; evaluations before `learning_starts` are never
shipped. The lower row is the time the validation days spent in path violation. Sample efficiency (steps to 50 %
and 80 % capture) is in the compute section.""",
        "sections.learning_curves_section(data)",
    ),
    (
        "3. One day: price, net power and production",
        """\
Price, the plant's net electrical power (interval means) and the product rate of every controller on one day.
The day is the report parameter `DAY`; by default the run's most volatile day (largest daily price spread,
max - min).""",
        "sections.day_power_section(data, DAY)",
    ),
    (
        "4. One day: constrained outputs",
        """\
Product tank holdup, product impurity, the temperature difference at the integrated reboiler-condenser and the
sump holdup, with the path bounds of the constraint table (dashed) and the terminal tank target (diamond at
24 h).""",
        "sections.day_constraints_section(data, DAY)",
    ),
    (
        "5. KPIs across the run's days",
        """\
Cost, savings against the economic steady state and capture of the bound's saving as IQM with stratified
bootstrap 95 % confidence intervals over days and seeds (at least 10 days); constraint violation integrals,
terminal tank and sump deviations and solver failures. A day is *suspicious* when some controller beat the
bound on it.""",
        "sections.kpi_section(data)",
    ),
    (
        "6. Compute",
        """\
Wall time of every decision (`act()`, once per 15-minute step; for the RL agents this is the policy's
inference, plus the tracking LMPC for RL-LMPC; a controller that re-plans every few steps looks its plan up in
between, so the median over the decisions that solved something is given apart) and the training cost of the RL
agents.""",
        "sections.compute_section(data)",
    ),
    (
        "7. The seed paper's claims",
        """\
On a run of the seed paper's own protocol (`benchmark/experiments/seed.toml`: DDPG with SB3's defaults, 10 000
steps on one price day, the seed's reward and observation), each claim of the paper (arXiv 2502.13714) with what
this run measured and a verdict: convergence steps from the learning curves, ΔT_IRC violation time, load
shifting (power-price correlation and savings), the terminal tank miss and the abstract's summary. Other runs
say that they are not of the seed protocol.""",
        "seed_claims.claims_section(data)",
    ),
)


# --------------------------------------------------------------------------------------------- kernel


def kernel_spec() -> KernelSpec:
    """The ipykernel spec of this interpreter; the project root goes on PYTHONPATH so that an uninstalled
    checkout works too."""
    path = os.pathsep.join(p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return KernelSpec(
        argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        display_name="Python 3 (ipykernel)",
        language="python",
        env={"PYTHONPATH": path},
        resource_dir="",
    )


class ThisInterpreterSpecs(KernelSpecManager):
    """Resolves the ``python3`` kernel to this interpreter; other names as Jupyter would."""

    def get_kernel_spec(self, kernel_name: str) -> KernelSpec:
        if kernel_name == KERNEL_NAME:
            return kernel_spec()
        return super().get_kernel_spec(kernel_name)


class ThisInterpreterKernelManager(AsyncKernelManager):
    """The kernel of this interpreter, over local IPC sockets (no open TCP ports)."""

    @default("transport")
    def _transport_default(self) -> str:
        return "ipc"

    @default("ip")
    def _ip_default(self) -> str:
        # IPC sockets are files named <ip>-<port>: an absolute path in a private directory, so that the
        # kernel (which runs in the report directory) and this process find the same files, and nothing is
        # left behind.
        self._socket_dir = tempfile.TemporaryDirectory(prefix="report-kernel-")
        return str(Path(self._socket_dir.name) / "kernel")

    @default("kernel_spec_manager")
    def _kernel_spec_manager_default(self) -> KernelSpecManager:
        return ThisInterpreterSpecs(data_dir=self.data_dir)


# --------------------------------------------------------------------------------------------- notebook


def _code(source: str, hide: bool = True) -> nbformat.NotebookNode:
    cell = nbformat.v4.new_code_cell(source.strip())
    if hide:
        cell.metadata["tags"] = [HIDE_INPUT_TAG]
    return cell


def _md(source: str) -> nbformat.NotebookNode:
    return nbformat.v4.new_markdown_cell(source.strip())


def make_notebook(
    store_path: str | Path, run_id: str, day: str | None, out_dir: str | Path
) -> nbformat.NotebookNode:
    """The report notebook of a run (not executed). ``day=None`` lets it pick the most volatile day."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {
        "name": KERNEL_NAME,
        "display_name": "Python 3 (ipykernel)",
        "language": "python",
    }
    nb.metadata["language_info"] = {
        "name": "python",
        "version": sys.version.split()[0],
        "mimetype": "text/x-python",
        "file_extension": ".py",
    }
    params = _code(
        f"# Parameters of this report\n"
        f"STORE_PATH = {str(store_path)!r}\n"
        f"RUN_ID = {run_id!r}\n"
        f"DAY = {day!r}  # None: the run's most volatile day (largest daily price spread)\n"
        f"OUT_DIR = {str(out_dir)!r}",
        hide=False,
    )
    params.metadata["tags"] = ["parameters"]
    nb.cells = [
        _md(f"# Benchmark report: run {md_code(run_id)}\n\n{INTRO}"),
        params,
        _code(
            "from reports import capture, sections, seed_claims\n"
            "from reports.data import load_run, resolve_day\n"
            "from reports.display import show\n"
            "data = load_run(STORE_PATH, RUN_ID, OUT_DIR)\n"
            "DAY = resolve_day(data.table['scenario'], DAY, data.trajectories)\n"
            "show(sections.header_section(data), OUT_DIR)"
        ),
    ]
    for heading, text, call in SECTIONS:
        nb.cells += [_md(f"## {heading}\n\n{text}"), _code(f"show({call}, OUT_DIR)")]
    return nb


def _safe_name(run_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", run_id).strip("._") or "run"


def _check_errors(nb: nbformat.NotebookNode) -> None:
    for i, cell in enumerate(nb.cells):
        for out in cell.get("outputs", []):
            if out.get("output_type") == "error":
                raise RuntimeError(f"report cell {i} failed: {out.get('ename')}: {out.get('evalue')}")


def export_html(nb: nbformat.NotebookNode) -> str:
    exporter = HTMLExporter(
        template_name=HTML_TEMPLATE, embed_images=True, exclude_input_prompt=True, exclude_output_prompt=True
    )
    hide = TagRemovePreprocessor(remove_input_tags={HIDE_INPUT_TAG}, enabled=True)
    exporter.register_preprocessor(hide, enabled=True)
    body, _ = exporter.from_notebook_node(nb)
    return body


def build_report(
    store_path: str | Path, run_id: str, out_dir: str | Path | None = None, day: str | None = None
) -> Path:
    """Generate, execute and export the report of ``run_id``; returns the path of ``report.html``.

    ``day`` is a scenario name of the run (``epex_da/2024-07-07``) or its date; default: the run's most
    volatile day (largest daily price spread). Raises FileNotFoundError / KeyError / ValueError with the valid
    choices before anything runs, and RuntimeError if the notebook fails.
    """
    from benchmark.store import Store

    store_file = Path(store_path).resolve()
    if not store_file.exists():
        raise FileNotFoundError(f"no result store at {store_file}: run `python -m benchmark run` first")
    store = Store(store_file, read_only=True)
    store.require_run(run_id)
    if day is not None:
        from reports.data import resolve_day

        day = resolve_day(store.cells(run_id)["scenario"], day)
    out = Path(out_dir).resolve() if out_dir is not None else DEFAULT_OUT / _safe_name(run_id)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob("fig_*.png"):  # a figure whose data is gone must not linger from an earlier build
        stale.unlink()

    nb = make_notebook(store_file, run_id, day, out)
    client = NotebookClient(
        nb,
        kernel_name=KERNEL_NAME,
        timeout=EXECUTION_TIMEOUT_S,
        kernel_manager_class=ThisInterpreterKernelManager,
        resources={"metadata": {"path": str(out)}},
    )
    started = time.perf_counter()
    try:
        client.execute()
    except CellExecutionError as err:
        raise RuntimeError(f"the report notebook failed (see {out / 'report.ipynb'}): {err}") from err
    finally:
        nb.metadata["report_execution_s"] = round(time.perf_counter() - started, 2)
        nbformat.write(nb, out / "report.ipynb")
    _check_errors(nb)
    html = out / "report.html"
    html.write_text(export_html(nb), encoding="utf-8")
    return html
