"""Spec files of parameter studies on the compression study (a block with a closed-form answer)."""
import textwrap

import pytest


@pytest.fixture
def write_spec(tmp_path):
    def write(body: str, name: str = "spec.toml"):
        p = tmp_path / name
        p.write_text('study = "compress"\n' + textwrap.dedent(body))
        return p

    return write
