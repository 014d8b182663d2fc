"""Spec files: every key is checked against the study's config before a case runs, and each
problem is one message that names the file and the key (no traceback)."""
import pytest
from typer.testing import CliRunner

from taichi_thorax.config import ConfigError
from taichi_thorax.params.spec import load_study
from thorax_cli.main import app


@pytest.mark.parametrize("body, command, match", [
    ('[set]\n"material.Epa" = 1.0\n[sweep]\ncases = [{pressure_Pa = 1.0}]\n', "sweep", r"key 'material\.Epa'"),
    ('[sweep]\ngrid = { "pressure_Pa" = [100.0, -5.0] }\n', "sweep", r"case 2.*key 'pressure_Pa'"),
    ('[sweep]\n', "sweep", r"needs a grid or cases"),
    ('[[parameters]]\nkey = "material.E_pa"\nlow = 5.0\nhigh = 1.0\n', "sensitivity", r"low \(5\.0\) must be below"),
    ('[[parameters]]\nkey = "material.nu"\nlow = 0.1\nhigh = 0.6\n', "sensitivity", r"material\.nu"),
    ('[[parameters]]\nkey = "material.E_pa"\nlow = 1.0\nhigh = 9.0\n', "calibrate", r"needs \[\[targets\]\]"),
    ('stduy = "x"\n', "sweep", r"key 'stduy': unknown key"),
    ('[sweep]\ncases = [{ "block.cells.5" = 3 }]\n', "sweep", r"no item 5 \(the vector has 3\)"),
    ('[sweep]\ncases = [{ "block.cells.1" = 0 }]\n', "sweep", r"key 'block\.cells\.1'"),
])
def test_bad_spec_names_the_key(write_spec, body, command, match):
    with pytest.raises(ConfigError, match=match):
        load_study(write_spec(body), command)


def test_unknown_study_and_cli_message(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('study = "breath"\n[sweep]\ncases = [{}]\n')
    with pytest.raises(ConfigError, match="unknown study 'breath'"):
        load_study(spec, "sweep")
    r = CliRunner().invoke(app, ["sweep", str(spec), "--workers", "0"])
    assert r.exit_code == 2 and "Traceback" not in r.output and "unknown study 'breath'" in r.output
