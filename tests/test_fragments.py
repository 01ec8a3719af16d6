"""Recipe fragments (``microbot train RECIPE --with FILE``): a YAML file of recipe sections becomes the dotted
overrides it amounts to, applied before the command line's, checked like them; bad files are one line."""
from __future__ import annotations

import json

import pytest

from microbot.commands import main as cli
from microbot.errors import ConfigError
from microbot.files.fragments import fragment_overrides
from microbot.recipes import load_recipe


def test_a_fragment_is_the_overrides_of_its_nested_keys(tmp_path):
    f = tmp_path / "fit.yaml"
    f.write_text("# microbot sysid\nrandomize:\n  moment: [0.84, 0.84]\n  action_delay: [0.1, 0.1]\n"
                 "  latency: [1, 1]\nenv:\n  max_latency: 1\nlog:\n  mcap: false\n")
    over = fragment_overrides(f)
    assert over == ["randomize.moment=[0.84, 0.84]", "randomize.action_delay=[0.1, 0.1]", "randomize.latency=[1, 1]",
                    "env.max_latency=1", "log.mcap=false"]
    cfg = load_recipe("quickstart", [*over, "env.max_latency=2"])  # the command line comes last and wins
    assert cfg.randomize.moment == [0.84, 0.84] and cfg.randomize.action_delay == [0.1, 0.1]
    assert cfg.env.max_latency == 2 and cfg.log.mcap is False


@pytest.mark.parametrize("text, why", [(None, "no such file"), ("[1, 2]", "mapping"), ("a: [1,", "not YAML")])
def test_a_bad_fragment_is_one_line_naming_it(tmp_path, text, why, capsys):
    f = tmp_path / "bad.yaml"
    if text is not None:
        f.write_text(text)
    with pytest.raises(ConfigError, match=why):
        fragment_overrides(f)
    assert cli(["train", "quickstart", "--with", str(f), "--run-dir", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--with {f}" in err[0] and not (tmp_path / "r").exists()


def test_a_fragment_key_that_is_not_a_recipe_key_is_refused_before_anything_is_written(tmp_path, capsys):
    f = tmp_path / "typo.yaml"
    f.write_text(json.dumps({"randomize": {"momnet": [1, 1]}}))
    assert cli(["train", "quickstart", "--with", str(f), "--run-dir", str(tmp_path / "r")]) == 2
    assert "momnet" in capsys.readouterr().err and not (tmp_path / "r").exists()
