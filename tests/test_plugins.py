"""Plug-in governors (issue 11): options from the file and from --set, an explicit plug-in folder,
an installed entry point, the same behaviour under ``coopctl`` and ``python -m coopctl``, and never
an implicit import from the current directory."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from coopctl.config import load_experiment, parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.simulation import build_governor, simulate
from coopctl.spec import ConfigError
from governors import resolve_kind

REPO = Path(__file__).resolve().parent.parent

PLUGIN = textwrap.dedent('''
    """A plug-in governor with an option: a fraction of the way to the target each period."""
    import dataclasses

    from coopctl.spec import param, validate
    from governors.base import Governor, UpdateInfo


    @dataclasses.dataclass(frozen=True)
    class Options:
        gain: float = param(0.5, "fraction of the way per period", gt=0, le=1)

        def __post_init__(self):
            validate(self, "governor.{name}")


    class {cls}(Governor):
        name = "{name}"
        Options = Options

        def _update(self, t, s, target):
            self.v = self.v + self.options.gain * (target - self.v)
            return UpdateInfo(rollouts=0, extra={{"gain": self.options.gain}})
''')

MARKER_MODULE = textwrap.dedent('''
    import pathlib
    pathlib.Path(__file__).with_name("IMPORTED").write_text("the current directory was imported from")
    from governors.base import Governor, UpdateInfo


    class Gov(Governor):
        name = "cwdgov"

        def _update(self, t, s, target):
            return UpdateInfo()
''')

EXPERIMENT = textwrap.dedent('''
    [model]
    T_max = 5.0
    [governor]
    kind = "{kind}"
    period = 0.2
    horizon = 2.0
    {extra}
    [governor.{name}]
    gain = 0.25
    [simulation]
    duration = 1.0
''')

# what pip writes as the `coopctl` console script (sys.path[0] is then the script's folder, not the
# current directory); run with this worktree's code on PYTHONPATH
CONSOLE_SCRIPT = "import sys\nfrom coopctl.cli import main\nif __name__ == '__main__':\n    sys.exit(main())\n"


@pytest.fixture
def work(tmp_path, monkeypatch):
    """tmp/plugins/<module>.py (a plug-in folder), tmp/site (an installed distribution with an entry
    point), tmp/cwdgov.py (a module in the current directory that records being imported)."""
    name = f"plug_{os.getpid()}_{abs(hash(str(tmp_path))) % 10**8}"
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / f"{name}.py").write_text(PLUGIN.format(name=name, cls="MyGov"))
    site = tmp_path / "site"
    site.mkdir()
    ep_name = f"{name}_ep"
    (site / f"{ep_name}_mod.py").write_text(PLUGIN.format(name=ep_name, cls="EpGov"))
    dist = site / f"{ep_name}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {ep_name}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[coopctl.governors]\n{ep_name} = {ep_name}_mod:EpGov\n")
    (tmp_path / "cwdgov.py").write_text(MARKER_MODULE)
    monkeypatch.chdir(tmp_path)
    return tmp_path, name, ep_name


def _write(folder: Path, kind: str, name: str, extra: str = "") -> Path:
    path = folder / "exp.toml"
    path.write_text(EXPERIMENT.format(kind=kind, name=name, extra=extra))
    return path


def test_plugin_options_from_the_file_and_from_set(work):
    tmp, name, _ = work
    path = _write(tmp, f"{name}:MyGov", name, 'plugin_path = ["plugins"]')  # relative to the file
    exp = load_experiment(path)
    assert exp.governor.options[name].gain == 0.25
    assert exp.governor.plugin_path == (str(tmp / "plugins"),)
    gov = build_governor(exp)
    assert type(gov).__name__ == "MyGov" and gov.options.gain == 0.25
    exp = load_experiment(path, [f"governor.{name}.gain=0.75"])
    traj = simulate(exp)
    assert traj.updates and compute_metrics(traj)["governor_updates"] == 4
    with pytest.raises(ConfigError, match=rf"governor\.{name}\.gain = 2\.0: out of range, allowed \(0, 1\]"):
        load_experiment(path, [f"governor.{name}.gain=2.0"])
    with pytest.raises(ConfigError, match=rf"unknown key governor\.{name}\.gian"):
        load_experiment(path, [f"governor.{name}.gian=0.5"])
    with pytest.raises(ConfigError, match=rf"unknown section \[governor\.other\]; known: .*{name}"):
        load_experiment(path, ["governor.other.gain=0.5"])


def test_installed_entry_point(work, monkeypatch):
    tmp, _, ep_name = work
    monkeypatch.syspath_prepend(str(tmp / "site"))  # an installed distribution with its entry point
    cls = resolve_kind(ep_name)
    assert cls.__name__ == "EpGov"
    exp = load_experiment(_write(tmp, ep_name, ep_name), [f"governor.{ep_name}.gain=0.5"])
    assert exp.governor.options[ep_name].gain == 0.5
    assert len(simulate(exp).updates) == 4
    with pytest.raises(ConfigError, match=r"unknown governor\.kind = 'no_such_gov'.*coopctl\.governors"):
        resolve_kind("no_such_gov")


def test_a_module_in_the_current_directory_is_not_imported(work):
    tmp, _, _ = work
    assert str(tmp) == os.getcwd()
    sys.path.insert(0, "")  # as python -m / python -c put it there: still not searched
    try:
        # not imported, and the one-line message says how to search it
        with pytest.raises(ConfigError, match=r"^governor.kind = 'cwdgov:Gov': module 'cwdgov' is in the current "
                                              r"folder \(.*cwdgov.py\), but the current directory is not searched; "
                                              r'add governor.plugin_path = \["\."\] to the experiment file') as err:
            parse_experiment({"governor": {"kind": "cwdgov:Gov"}})
        assert "\n" not in str(err.value) and "cwdgov" not in sys.modules
    finally:
        sys.path.remove("")
    assert not (tmp / "IMPORTED").exists()
    # named explicitly, it is found
    exp = parse_experiment({"governor": {"kind": "cwdgov:Gov", "plugin_path": ["."]}})
    assert (tmp / "IMPORTED").exists() and exp.governor.plugin_path == (str(tmp),)


@pytest.mark.parametrize("name", ["none", "erg"])
def test_a_plugin_named_like_a_builtin_is_an_error(work, name):
    tmp, _, _ = work
    (tmp / "plugins" / f"clash_{name}.py").write_text(PLUGIN.format(name=name, cls="Clash"))
    with pytest.raises(ConfigError, match=f"its name '{name}' is a built-in kind"):
        resolve_kind(f"clash_{name}:Clash", [str(tmp / "plugins")])


def _run(how: str, args: list[str], cwd: Path, pythonpath: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*pythonpath, str(REPO)])}
    if how == "console":
        script = cwd / "bin" / "coopctl"
        script.parent.mkdir(exist_ok=True)
        script.write_text(CONSOLE_SCRIPT)
        cmd = [sys.executable, str(script), *args]
    else:
        cmd = [sys.executable, "-m", "coopctl", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("how", ["console", "module"])
def test_coopctl_and_python_m_coopctl_behave_the_same(work, how):
    tmp, name, ep_name = work
    # a module in the current directory: refused, not imported, one line
    cwd_exp = _write(tmp, "cwdgov:Gov", "cwdgov")
    r = _run(how, ["run", str(cwd_exp), "--out", str(tmp / "o1")], tmp, [])
    assert r.returncode == 2, r.stderr
    assert "current directory is not searched" in r.stderr and len(r.stderr.splitlines()) == 1
    assert not (tmp / "IMPORTED").exists() and not (tmp / "o1").exists()
    # an explicit --plugin-path, with an option from the file and one from --set
    exp = _write(tmp, f"{name}:MyGov", name)
    r = _run(how, ["run", str(exp), "--out", str(tmp / "o2"), "--plugin-path", "plugins",
                   "--set", f"governor.{name}.gain=0.5"], tmp, [])
    assert r.returncode == 0, r.stderr
    assert '"governor_updates": 4' in (tmp / "o2" / "metrics.json").read_text()
    # an installed entry point
    exp = _write(tmp, ep_name, ep_name)
    r = _run(how, ["run", str(exp), "--out", str(tmp / "o3"), "--set", f"governor.{ep_name}.gain=0.5"], tmp,
             [str(tmp / "site")])
    assert r.returncode == 0, r.stderr
