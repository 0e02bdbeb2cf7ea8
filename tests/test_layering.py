"""The tree is a picture of docs/DESIGN.md: who may import whom, and the DBC as the one list of names."""
from __future__ import annotations

import math

import ast
import dataclasses
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from dbc.codec import Codec
from ecu_emulators.params import DEFAULT_VEHICLE, VehicleParams
from ecu_emulators.registry import NODES

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("dbc", "tcu", "ecu_emulators", "hil_bench")
#: package -> the project packages it must never import
FORBIDDEN = {
    "dbc": {"tcu", "ecu_emulators", "hil_bench"},
    "tcu": {"ecu_emulators", "hil_bench"},
    "ecu_emulators": {"tcu", "hil_bench"},
    "hil_bench": set(),
}


def imported_packages(path: Path) -> set[str]:
    """The top-level project packages a module imports (absolute imports; relative ones stay inside)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out & set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_import_rules(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files
    bad = {str(f.relative_to(ROOT)): sorted(imported_packages(f) & FORBIDDEN[package]) for f in files}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_bench_is_the_one_package_that_composes_both():
    used = set().union(*(imported_packages(f) for f in (ROOT / "hil_bench").rglob("*.py")))
    assert {"tcu", "ecu_emulators", "dbc"} <= used


def test_import_rule_check_sees_a_forbidden_import(tmp_path):
    """The checker itself: a module that imports across the rule is caught, however it spells it."""
    f = tmp_path / "m.py"
    f.write_text("import os\nfrom tcu.control import mpc\nimport ecu_emulators.plant as p\nfrom . import x\n")
    assert imported_packages(f) == {"tcu", "ecu_emulators"}


def test_no_module_hides_an_import_inside_a_function():
    """An import inside a function hid the cycle tcu.params -> tcu.control (issue 23): every project module
    imports at its top (or under ``if TYPE_CHECKING``), but for optional packages, which it names."""
    hidden = {}
    for f in sorted((ROOT / "tcu").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inner in ast.walk(node):
                    if isinstance(inner, ast.ImportFrom) and inner.level == 0 and inner.module \
                            and inner.module.split(".")[0] in PACKAGES:
                        hidden.setdefault(str(f.relative_to(ROOT)), []).append(inner.module)
    # tcu.control's lazy names (PEP 562) and the console script (the TCU's modules read the DBC at import:
    # a missing one is exit status 2, dbc.cli.guarded) import on purpose when first used
    assert {k: v for k, v in hidden.items() if k not in ("tcu/control/__init__.py", "tcu/cli.py")} == {}


def test_the_parameter_file_loader_needs_only_the_set_points_of_the_controller():
    """No cycle: tcu.params imports tcu.control's set points, not the controller (which imports tcu.params)."""
    code = "import sys, tcu.params; print(' '.join(sorted(m for m in sys.modules if m.startswith('tcu.'))))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert r.stdout.split() == ["tcu.control", "tcu.control.setpoints", "tcu.params"], r.stdout


# --- the registry of nodes against the DBC and the vehicle file -----------------------------------

def test_every_dbc_node_but_the_tcu_is_an_emulator_in_the_registry():
    codec = Codec()
    senders = {s.sender for s in codec.by_name.values() if s.diag is None}  # a tester's requests: from outside
    assert {n.dbc_node for n in NODES} == senders - {"TCU"}
    assert len({n.name for n in NODES}) == len(NODES)


def test_registry_matches_the_vehicle_file_and_its_dataclass():
    doc = tomllib.loads(DEFAULT_VEHICLE.read_text())
    sections = [s for n in NODES for s in n.sections]
    assert sorted(sections) == sorted(doc) and len(set(sections)) == len(sections)
    assert {n.params_field for n in NODES} == {f.name for f in dataclasses.fields(VehicleParams)}


def test_the_type_checkers_vehicle_params_are_the_registrys():
    """ecu_emulators/params.py declares VehicleParams for mypy (under TYPE_CHECKING), which cannot follow
    make_dataclass: its fields and their types are the registry's, in order."""
    tree = ast.parse((ROOT / "ecu_emulators" / "params.py").read_text())
    declared = next(n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == "VehicleParams")
    fields = [(a.target.id, ast.unparse(a.annotation)) for a in declared.body
              if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)]
    assert fields == [(n.params_field, n.params_type.__name__) for n in NODES]
    assert [f.name for f in dataclasses.fields(VehicleParams)] == [n.params_field for n in NODES]


# --- every message and signal name an emulator adapter uses is the DBC's --------------------------

def adapter_uses(path: Path) -> tuple[str | None, list[tuple[str, str, tuple[str, ...]]]]:
    """(NODE, [(call, message, signals)]) for ``self.send("M", {"S": ...})``, ``self.signal("M", "S", ...)``,
    ``self.fresh("M")`` calls with literal names in one adapter module."""
    tree = ast.parse(path.read_text(), str(path))
    node_name, uses = None, []
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "NODE" for t in n.targets):
            node_name = n.value.value
        if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and isinstance(n.func.value, ast.Name)
                and n.func.value.id == "self" and n.func.attr in ("send", "signal", "fresh")):
            continue
        args = n.args
        if not args or not isinstance(args[0], ast.Constant):
            continue
        if n.func.attr == "send" and len(args) > 1 and isinstance(args[1], ast.Dict):
            uses.append(("send", args[0].value, tuple(k.value for k in args[1].keys)))
        elif n.func.attr == "signal":
            uses.append(("signal", args[0].value, (args[1].value,)))
        elif n.func.attr == "fresh":
            uses.append(("fresh", args[0].value, ()))
    return node_name, uses


ADAPTERS = sorted((ROOT / "ecu_emulators").glob("*/adapter.py"))


@pytest.mark.parametrize("path", ADAPTERS, ids=lambda p: p.parent.name)
def test_adapter_names_are_the_dbc_s(path):
    codec = Codec()
    node, uses = adapter_uses(path)
    assert node in {n.dbc_node for n in NODES}
    assert uses, "no literal send/signal call found: the check would pass vacuously"
    received = {s.name for s in codec.received_by(node)}
    sent = {s.name: s for s in codec.sent_by(node)}
    for call, message, signals in uses:
        if call == "send":
            assert message in sent, (node, message)
            assert set(signals) == set(sent[message].payload), (node, message)  # every payload signal, no other
        else:
            assert message in received, (node, message)
            assert set(signals) <= set(codec.by_name[message].payload), (node, message, signals)


def test_every_emulator_sends_each_message_the_dbc_gives_it():
    codec = Codec()
    for path in ADAPTERS:
        node, uses = adapter_uses(path)
        assert {m for c, m, _ in uses if c == "send"} == {s.name for s in codec.sent_by(node)}, node


def test_adapter_check_catches_a_name_the_dbc_does_not_have(tmp_path):
    f = tmp_path / "adapter.py"
    f.write_text('class X:\n    NODE = "ECM"\n    def publish(self):\n'
                 '        self.send("ECM_Status", {"EngineSpeed": 1, "EngineTorqueActual": 2, "AccelPedal": 3})\n')
    node, uses = adapter_uses(f)
    codec = Codec()
    assert node == "ECM" and set(uses[0][2]) != set(codec.by_name["ECM_Status"].payload)


def test_periods_come_from_the_dbc_cycle_time():
    codec = Codec()
    for n in NODES:
        assert codec.period_s(n.dbc_node) == pytest.approx(
            math.gcd(*(m.cycle_time for m in codec.db.messages if m.senders == [n.dbc_node] and m.cycle_time)) / 1000.0)
    # the bench's tick: the shortest cycle time every message's is a multiple of (HIL_Sync's)
    assert codec.tick_s == pytest.approx(codec.by_name["HIL_Sync"].cycle_time_s)
    assert all(round(s.cycle_time_s * 1000) % round(codec.tick_s * 1000) == 0 for s in codec.by_name.values())
