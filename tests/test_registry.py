"""The registry of the control laws: its contents, its errors, and that every reader uses it."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from dataclasses import FrozenInstanceError
from pathlib import Path

import pytest

import morphsim.control
from morphsim.control import laws, registry
from morphsim.control.data import ControllerData
from morphsim.control.registry import AISMC, HINF, ISMC, LAWS, SMC, LawSpec, law_spec, make_law
from morphsim.control.smc import SMCLaw
from morphsim.errors import InputError


def test_the_four_laws_in_their_fixed_order():
    assert list(LAWS) == ["aismc", "ismc", "smc", "hinf"]
    assert [s.display_name for s in LAWS.values()] == ["AISMC", "ISMC", "SMC", "LFR-H∞"]
    assert [s.fmu_model for s in LAWS.values()] == ["AISMC", "ISMC", "SMC", "LFRHinf"]
    assert [s.law_class for s in LAWS.values()] == [laws.AISMCLaw, laws.ISMCLaw, SMCLaw,
                                                    laws.HInfLaw]  # fmt: skip
    assert [AISMC, ISMC, SMC, HINF] == list(LAWS.values())
    assert all(key == s.key for key, s in LAWS.items())


def test_gains_diagnostics_and_surfaces():
    assert AISMC.gain_names == ("mu", "delta", "eta", "epsilon")
    assert AISMC.defaults == {"mu": 2.5, "delta": 200.0, "eta": 0.15, "epsilon": 0.10}
    assert ISMC.gain_names == ("mu", "delta") and SMC.gain_names == ("k2", "phi")
    assert SMC.defaults == {"k2": 20.0, "phi": 0.01} and HINF.gains == ()
    assert [d.name for d in AISMC.diagnostics] == ["s_norm", "A_hat", "w_hat"]
    assert [d.name for d in ISMC.diagnostics] == ["s_norm"]
    assert [d.name for d in SMC.diagnostics] == ["sigma_norm"] and HINF.diagnostics == ()
    assert [s.key for s in LAWS.values() if s.surface_weights] == ["aismc", "ismc"]


@pytest.mark.parametrize("spec", LAWS.values(), ids=list(LAWS))
def test_every_gain_default_lies_in_its_range(spec: LawSpec):
    assert len(set(spec.gain_names)) == len(spec.gains)
    for g in spec.gains:
        assert math.isfinite(g.default) and g.low <= g.default <= g.high, g
        assert g.unit and g.description


def test_the_registry_is_read_only():
    with pytest.raises(TypeError):
        LAWS["pid"] = AISMC  # type: ignore[index]
    with pytest.raises(FrozenInstanceError):
        AISMC.key = "x"  # type: ignore[misc]


def test_exports():
    assert set(registry.__all__) <= set(morphsim.control.__all__)
    assert morphsim.control.LAWS is LAWS and morphsim.control.make_law is make_law


@pytest.mark.parametrize("key", ["pid", "Hinf", "LFRHinf", "", None, ["aismc"]])
def test_an_unknown_law_names_itself_and_the_valid_ones(key):
    for call in (lambda: law_spec(key), lambda: make_law(key, None)):
        with pytest.raises(InputError, match=r"unknown control law .*; valid laws: aismc, ismc, "
                                             r"smc, hinf"):  # fmt: skip
            call()


def test_bad_gains_are_refused_before_the_law_is_built():
    with pytest.raises(InputError, match=r"'hinf' has no gain mu; its gains: none"):
        make_law("hinf", None, mu=1.0)
    with pytest.raises(InputError, match=r"'smc' has no gain eta; its gains: k2, phi"):
        make_law("smc", None, eta=1.0)
    for value in (-1.0, math.inf, math.nan, "2", True, 2e6):
        with pytest.raises(InputError, match=r"'aismc': mu = .* must be a number in \[0, 1e\+06\]"):
            make_law("aismc", None, mu=value)


def test_make_law_fills_the_defaults_and_calls_the_factory():
    calls = []
    spec = LawSpec("x", "X", "X", laws.HInfLaw, gains=AISMC.gains,
                   factory=lambda data, **g: calls.append((data, g)) or "law")  # fmt: skip
    assert spec.build("data", {"mu": 1.0}) == "law" and calls == [("data", {"mu": 1.0})]


@pytest.fixture(scope="module")
def data(design_dir):
    return ControllerData.from_controller_artefact(design_dir[1])


def test_make_law_builds_each_law_as_before(data):
    """With no gains, each law equals its class's defaults (the old ``cli.make_law``)."""
    a = make_law("aismc", data)
    assert type(a) is laws.AISMCLaw and a.gains == laws.PAPER_AISMC
    i = make_law("ismc", data, mu=1.5)
    assert type(i) is laws.ISMCLaw and (i.gains.mu, i.gains.delta) == (1.5, laws.PAPER_AISMC.delta)
    s = make_law("smc", data)
    assert type(s) is SMCLaw and (s.k2, s.phi) == (20.0, 0.01)
    assert type(make_law("hinf", data)) is laws.HInfLaw


def test_the_readers_use_the_registry():
    from morphsim.analysis.run_figures import LAW_STYLES
    from morphsim.cli import build_parser
    from morphsim.paper import PAPER_CASE2, load_build_fmus
    from morphsim.scenario import CONTROLLER_FMUS

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    simulate = sub.choices["simulate"]
    choices = next(a.choices for a in simulate._actions if a.dest == "controller")
    assert list(choices) == list(LAWS)
    assert CONTROLLER_FMUS == {k: s.fmu_model for k, s in LAWS.items()}
    assert list(LAW_STYLES) == list(LAWS)
    assert [st.name for st in LAW_STYLES.values()] == [s.display_name for s in LAWS.values()]
    assert LAW_STYLES["hinf"].label == r"LFR-H$_\infty$"
    assert set(PAPER_CASE2) == {"aismc", "hinf"}
    units = [u for u in load_build_fmus().UNITS if u.adapter == "controller/controller_slave.py"]
    assert [(u.key, u.model, u.body) for u in units] == [
        (s.key, s.fmu_model, f'law = "{s.key}"') for s in LAWS.values()
    ]


def _string_constants(tree: ast.AST) -> set[str]:
    """The string constants of a module, its docstrings (module, class, function) left out."""
    docstrings = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
            if isinstance(body[0].value, ast.Constant):
                docstrings.add(id(body[0].value))
    return {
        n.value
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docstrings
    }


def test_the_law_names_are_string_literals_in_the_registry_only():
    root = Path(__file__).resolve().parents[1]
    names = {"Hinf", "LFR-H-infinity", "H-infinity", "LFR-Hinf"}
    for spec in LAWS.values():
        names |= {spec.key, spec.display_name, spec.fmu_model, spec.key.upper()}
    where = {}
    for path in sorted([*root.glob("src/**/*.py"), *root.glob("fmus/**/*.py")]):
        found = names & _string_constants(ast.parse(path.read_text(encoding="utf-8")))
        if found:
            where[path.relative_to(root).as_posix()] = sorted(found)
    assert list(where) == ["src/morphsim/control/registry.py"], where


def test_the_schedule_imports_without_the_laws():
    """The package re-exports the registry lazily: the schedule FMU's import stays small."""
    code = (
        "import sys, morphsim.control.schedule\n"
        "assert 'morphsim.control.laws' not in sys.modules, 'laws imported'\n"
        "from morphsim.control import LAWS\n"
        "assert 'morphsim.control.laws' in sys.modules and 'aismc' in LAWS\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
