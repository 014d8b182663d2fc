"""One CLI convention: every command that reads a model mesh takes `--mesh/-m`, every command
that writes takes `--out/-o`, every study command takes `--json`; the old spellings still work."""
import json

import pytest
import typer
from typer.testing import CliRunner

from thorax_cli.main import app

COMMANDS = typer.main.get_command(app).commands
MESH = ("mesh", "info", "render", "breathe", "validate", "ribs", "export")
OUT = ("mesh", "render", "import", "breathe", "validate", "convergence", "ribs", "activation", "sweep",
       "sensitivity", "calibrate", "compress", "export")
JSON = ("info", "breathe", "validate", "convergence", "ribs", "bench", "sweep", "sensitivity", "calibrate",
        "compress", "export")


def _opts(name: str) -> dict:
    return {o: p for p in COMMANDS[name].params if p.param_type_name == "option" for o in p.opts}


@pytest.mark.parametrize("name", MESH)
def test_mesh_option(name):
    o = _opts(name)
    assert "--mesh" in o and "-m" in o and o["--mesh"] is o["-m"], name


@pytest.mark.parametrize("name", OUT)
def test_out_option(name):
    o = _opts(name)
    assert "--out" in o and "-o" in o and o["--out"] is o["-o"], name


@pytest.mark.parametrize("name", JSON)
def test_json_option(name):
    assert "--json" in _opts(name), name


def test_info_by_option_and_by_the_old_positional():
    r = CliRunner()
    a = r.invoke(app, ["info", "--mesh", "coarse", "--json"])
    b = r.invoke(app, ["info", "coarse", "--json"])
    assert a.exit_code == 0 and b.exit_code == 0
    assert json.loads(a.output) == json.loads(b.output)
    c = r.invoke(app, ["info", "coarse", "--mesh", "default"])
    assert c.exit_code == 2 and "two meshes" in c.output and "Traceback" not in c.output
    d = r.invoke(app, ["info"])
    assert d.exit_code == 2 and "--mesh" in d.output
