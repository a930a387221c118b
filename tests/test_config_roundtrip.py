"""The configuration written once (issue 27): every experiment reparses from its own dump, and every
single field of every section moves the sweep point's key.

The fields are enumerated from the records (``dataclasses.fields`` of each section's class, the
governors' option classes from the registry, the plug-in's from its class), never from a hand list,
so a field added tomorrow is checked without touching this file.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
import tomllib
from collections.abc import Iterator, Mapping
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopctl.config import Experiment, dump_experiment, parse_experiment
from coopctl.plants.rod.model import MEASURED_STATES
from coopctl.spec import ConfigError
from coopctl.sweep.grid import resolve_point
from coopctl.sweep.keys import point_key
from governors import REGISTRY, resolve_kind

PLUGIN = textwrap.dedent('''
    import dataclasses

    from coopctl.spec import param, validate
    from governors.base import Governor, UpdateInfo


    @dataclasses.dataclass(frozen=True)
    class Options:
        gain: float = param(0.5, "fraction of the way per period", gt=0, le=1)
        mode: str = param("plain", "a choice", choices=("plain", "fancy"))
        count: int = param(3, "a count", ge=1)
        on: bool = param(True, "a switch")

        def __post_init__(self):
            validate(self, "governor.rtgov")


    class RoundTrip(Governor):
        name = "rtgov"
        Options = Options
        supports_robust = True

        def _update(self, t, s, target):
            self.v = self.v + self.options.gain * (target - self.v)
            return UpdateInfo(rollouts=0)
''')


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plug")
    (folder / "rtplug.py").write_text(PLUGIN)
    return str(folder)


def _rich_base(plugin_dir: str, kind: str) -> dict[str, Any]:
    """An experiment with every section present, so that every field can be varied on its own."""
    return {
        "title": "round trip",
        "plant": {"kind": "rod", "plugin_path": [plugin_dir]},
        "nominal_model": {"T_max": 0.9, "I_b": 2.5},
        "model": {"I_b": 2.2, "zeta_alpha": 0.12},
        "controller_model": {"m_a": 0.105},
        "controller": {"k_i": 0.001},
        "initial": {"alpha": 1.5, "x": 0.1},
        "reference": {"x": 0.4, "alpha": 2.0},
        "governor": {"kind": kind, "horizon": 4.0, "plugin_path": [plugin_dir],
                     "prediction_model": {"I_b": 2.4},
                     **{name: {} for name in REGISTRY if name != "none"},
                     **({"rtgov": {"gain": 0.4}} if ":" in kind else {})},
        "constraints": {"x_bounds": True, "x_min": -2.0, "x_max": 2.0},
        "disturbances": {"noise_states": ["alpha"], "noise_std": [0.001], "noise_seed": 3,
                         "noise_bound": {"x": 0.002}, "rod_torque": 0.01, "controller_sample_time": 0.0005,
                         "actuator_delay": 0.0005},
        "uncertainty": {"model": {"I_b": [2.0, 3.0]}, "noise": {"x": 0.002}, "disturbance_torque": [0.0, 0.02],
                        "scenarios": "vertices+samples", "samples": 2, "enabled": False},
        "simulation": {"duration": 2.0},
    }


def _key(data: Mapping[str, Any]) -> str:
    point = resolve_point(0, (), data)
    assert point.error is None, point.error
    return point_key(point.config, "code", None)


def _alternatives(value: Any, meta: Mapping[str, Any], path: tuple[str, ...] = ()) -> Iterator[Any]:
    """Other values of a field, from its declaration (type, range, choices); validity is the parser's."""
    if path == ("governor", "kind"):  # an open string: the registry holds its other values
        yield from (k for k in sorted(REGISTRY) if k != value)
    if isinstance(value, bool):
        yield not value
    elif isinstance(value, str):
        for c in meta.get("choices") or ():
            if c != value:
                yield c
        if not meta.get("choices"):
            yield value + "x" if value else "x"
    elif isinstance(value, int):
        yield from (value + 1, value * 2, value - 1)
    elif isinstance(value, float):
        steps = (1.25, 0.8, 2.0, 0.5, 1.01, 0.99) if value != 0 else ()
        yield from (value * f for f in steps)
        yield from (value + d for d in (0.01, -0.01, 0.1, 1e-4))
    elif isinstance(value, list):
        if value and all(isinstance(z, str) for z in value):
            for name in MEASURED_STATES:  # a state-name list (noise_states); other lists are paths
                if name not in value:
                    yield [name, *value[1:]]
            yield [*value, "/tmp"]
        elif value:
            yield [z * 1.5 if z else 0.01 for z in value]
            yield [z * 0.5 for z in value]
    elif isinstance(value, dict):
        for k, v in value.items():
            for alt in _alternatives(v, {}):
                yield {**value, k: alt}


def _record_at(exp: Experiment, prefix: tuple[str, ...]) -> Any:
    node: Any = exp
    for part in prefix:
        node = node.options[part] if part in getattr(node, "options", {}) else getattr(node, part)
    return node


def _field_paths(exp: Experiment) -> Iterator[tuple[tuple[str, ...], Any, Mapping[str, Any]]]:
    """(path in the TOML data, current value, field metadata) of every field of every section,
    enumerated from the records."""
    data = exp.to_dict()
    records: list[tuple[tuple[str, ...], Any]] = []
    for f in dataclasses.fields(exp):
        value = getattr(exp, f.name)
        if dataclasses.is_dataclass(value):
            records.append(((f.name,), value))
        elif f.name == "title":
            yield ("title",), value, {}
    gov = exp.governor
    if gov.prediction_model is not None:
        records.append((("governor", "prediction_model"), gov.prediction_model))
    records += [(("governor", name), opts) for name, opts in gov.options.items()]
    for prefix, record in records:
        derived = set(record.derived_keys()) if hasattr(record, "derived_keys") else set()
        table = data
        for part in prefix:
            table = table[part]
        for f in dataclasses.fields(record):
            value = getattr(record, f.name)
            if f.name in derived or value is None:
                continue
            if dataclasses.is_dataclass(value) or f.name == "options":
                continue  # nested records (options, prediction_model) are walked as their own records
            # every field the record has must be in its dump: a field left out is the bug of issue 27
            assert f.name in table, f"{'.'.join((*prefix, f.name))} is missing from the experiment's dump"
            yield (*prefix, f.name), table[f.name], f.metadata


def _set(data: dict[str, Any], path: tuple[str, ...], value: Any, exp: Experiment | None = None) -> dict[str, Any]:
    """``data`` with one field changed; the keys the changed record then derives (its own
    ``derived_keys``, e.g. ``initial.at_equilibrium = true``) are dropped, as its dump drops them."""
    out = tomllib.loads(tomllib_dump(data))
    node = out
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    if path == ("governor", "kind"):  # a plug-in's option table is allowed only beside its own kind
        for name in [k for k, v in node.items() if isinstance(v, dict) and k not in REGISTRY]:
            if name != "prediction_model":
                node.pop(name)
    record = _record_at(exp, path[:-1]) if exp is not None and len(path) > 1 else None
    if record is not None and hasattr(record, "derived_keys"):
        try:
            changed = dataclasses.replace(record, **{path[-1]: value})
        except (ConfigError, TypeError):
            return out
        for key in changed.derived_keys():
            node.pop(key, None)
    return out


def tomllib_dump(data: Mapping[str, Any]) -> str:
    import tomli_w

    return tomli_w.dumps(data)


def _check_every_field_moves_the_key(exp: Experiment) -> tuple[int, list[str]]:
    """Vary each field alone; every valid change that changes the experiment must change the key.

    Returns the number of fields varied and the fields no valid single change was found for.
    """
    data = tomllib.loads(dump_experiment(exp))
    base_key = _key(data)
    varied, stuck = 0, []
    for path, value, meta in _field_paths(exp):
        moved = False
        for alt in _alternatives(value, meta, path):
            if isinstance(alt, float) and not math.isfinite(alt):
                continue
            try:
                changed = parse_experiment(_set(data, path, alt, exp))
            except ConfigError:
                continue
            if changed == exp:
                continue
            assert _key(changed.to_dict()) != base_key, f"changing {'.'.join(path)} kept the sweep key"
            assert parse_experiment(tomllib.loads(dump_experiment(changed))) == changed, ".".join(path)
            moved = True
            break
        varied += moved
        if not moved:
            stuck.append(".".join(path))
    return varied, stuck


def test_every_field_of_a_full_experiment_moves_the_key(plugin_dir):
    """Every section present, every registered governor's options and a plug-in's: no field may be
    left out of the dump (each one must be variable and move the key)."""
    exp = parse_experiment(_rich_base(plugin_dir, "rtplug:RoundTrip"))
    assert parse_experiment(tomllib.loads(dump_experiment(exp))) == exp
    varied, stuck = _check_every_field_moves_the_key(exp)
    names = {".".join(p) for p, _, _ in _field_paths(exp)}
    for required in ("governor.early_termination", "governor.plugin_path", "governor.rtgov.count",
                     "governor.bisection.tolerance", "uncertainty.noise", "disturbances.noise_bound"):
        assert required in names
    # plant.kind has no other valid value for this base: its sections are the rod's (another plant's records
    # refuse the rod's keys); its dump and reparse are checked above.  The
    # general plants' weights (governor.erg.state_weights, governor.mpc.weights) are refused on the rod, this
    # base's plant; tests/test_linear_property.py sets them on a linear plant
    general = ["governor.erg.state_weights", "governor.mpc.weights"]
    assert stuck == ["plant.kind", *general], f"fields no single valid change was found for: {stuck}"
    assert varied == len(names) - 3 > 120


@st.composite
def experiments(draw, plugin_dir: str) -> dict[str, Any]:
    """Random valid experiment data: a random subset of the rich base's fields perturbed from their
    declarations, any governor kind (the plug-in included) with random options, a box on or off."""
    # (the rich base is the rod's: a governor for linear plants only is refused on it, in one line)
    kind = draw(st.sampled_from(sorted(k for k in REGISTRY if not REGISTRY[k].linear_only) + ["rtplug:RoundTrip"]))
    base = _rich_base(plugin_dir, kind)
    if draw(st.booleans()):
        base["uncertainty"]["enabled"] = True
        base["uncertainty"]["model"] = {"I_b": [2.0, 3.0]}
    exp = parse_experiment(base)
    paths = list(_field_paths(exp))
    data = tomllib.loads(dump_experiment(exp))
    for i in draw(st.lists(st.integers(0, len(paths) - 1), max_size=8, unique=True)):
        path, value, meta = paths[i]
        options = [a for a in _alternatives(value, meta, path) if not (isinstance(a, float) and not math.isfinite(a))]
        if not options:
            continue
        candidate = _set(data, path, draw(st.sampled_from(options)), exp)
        try:
            parse_experiment(candidate)
        except ConfigError:
            continue  # a combination no experiment allows: keep the previous data
        data = candidate
    return data


@settings(max_examples=8)
@given(data=st.data())
def test_random_experiments_round_trip_and_key_every_field(plugin_dir, data):
    raw = data.draw(experiments(plugin_dir))
    exp = parse_experiment(raw)
    assert parse_experiment(tomllib.loads(dump_experiment(exp))) == exp
    varied, _ = _check_every_field_moves_the_key(exp)
    assert varied > 100


def test_plugin_options_are_written(plugin_dir):
    exp = parse_experiment(_rich_base(plugin_dir, "rtplug:RoundTrip"))
    table = exp.to_dict()["governor"]
    assert table["rtgov"] == {"gain": 0.4, "mode": "plain", "count": 3, "on": True}
    assert resolve_kind("rtplug:RoundTrip", exp.governor.plugin_path).name == "rtgov"


def test_early_termination_off_reruns_off(tmp_path):
    """The bug: a run with early_termination = false wrote a config.toml that reran with it on."""
    from coopctl.config import load_experiment

    exp = parse_experiment({"governor": {"kind": "bisection", "early_termination": False}})
    path = tmp_path / "config.toml"
    path.write_text(dump_experiment(exp))
    again = load_experiment(path)
    assert again.governor.early_termination is False
    assert again == exp
