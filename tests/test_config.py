"""The typed configuration: appendix B defaults, TOML round trip, errors naming the key."""

from __future__ import annotations

import pytest

from handtrack_cli.cli import main
from handtrack_cli.config import Config, load_config, to_toml
from handtrack_cli.errors import ConfigError


def test_defaults_are_appendix_b():
    c = Config()
    assert (c.pso.particles, c.pso.generations, c.pso.randomize_every) == (16, 16, 3)
    assert (c.pso.c1, c.pso.c2) == (2.8, 1.3)
    assert (c.objective.lambda1, c.objective.lambda2, c.objective.lambda3) == (0.006, 1.0, 0.5)
    assert (c.objective.tau_m1_mm, c.objective.tau_m2_mm, c.objective.tau_m3_mm) == (40, 40, 50)
    assert c.objective.epsilon1 == 0.001
    assert (c.segment.depth_min_m, c.segment.depth_max_m) == (0.4, 0.9)
    assert (c.skin.strong_probability, c.skin.weak_probability) == (0.40, 0.65)
    assert (c.init.aa_amplitude, c.init.fe_amplitude, c.init.quaternion_amplitude) == (0.15, 0.15, 0.5)
    assert (c.init.xy_amplitude_m, c.init.z_amplitude_m, c.init.amplitude_scale_max) == (0.03, 0.015, 0.3)


def test_toml_round_trip(tmp_path):
    c = Config().override({"pso.particles": 64, "render.backend": "egl", "init.place_at_blob": False})
    p = tmp_path / "c.toml"
    p.write_text(to_toml(c))
    assert load_config(p) == c


def test_partial_file_keeps_other_defaults(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[pso]\ngenerations = 25\n")
    c = load_config(p)
    assert c.pso.generations == 25 and c.pso.particles == 16


@pytest.mark.parametrize("text, key", [
    ("[pso]\nparticle = 3\n", "pso.particle"),
    ("[nope]\nx = 1\n", "nope"),
    ("[pso]\nparticles = 'many'\n", "pso.particles"),
    ("[pso]\nparticles = 1.5\n", "pso.particles"),
    ("[objective]\nlambda1 = true\n", "objective.lambda1"),
    ("[segment]\ndepth_min_m = 2.0\n", "segment.depth_min_m"),
    ("[pso]\nc1 = 1.0\nc2 = 1.0\n", "pso.c1"),
    ("[landmarks]\nblob_articulations = 'open-palm, claw'\n", "landmarks.blob_articulations"),
    ("[tracking]\nbackward_frames = -1\n", "tracking.backward_frames"),
    ("[tracking]\nbackward_generations = -1\n", "tracking.backward_generations"),
    # each key of a group of checks is named itself, not its group's first
    ("[landmarks]\nblob_rolls = 0\n", "landmarks.blob_rolls"),
    ("[candidate]\nfill_holes_px = -2\n", "candidate.fill_holes_px"),
    ("[landmarks]\nprobe_every = 0\n", "landmarks.probe_every"),
    ("[objective]\nlandmark_cap = 0.0\n", "objective.landmark_cap"),
    ("[objective]\nlambda1 = -1.0\n", "objective.lambda1"),
    ("[tracking]\nloss_score = -1.0\n", "tracking.loss_score"),
    ("[render]\negl_device = -1\n", "render.egl_device"),
    ("[hand]\nhand_scale = 100.0\n", "hand.hand_scale"),
])
def test_bad_files_name_the_key(tmp_path, text, key):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert key in str(e.value) and str(p) in str(e.value)


def test_invalid_toml_is_one_line(tmp_path, capsys):
    p = tmp_path / "c.toml"
    p.write_text("[pso\n")
    assert main(["config", "--config", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not valid TOML" in err[0] and str(p) in err[0]


def test_config_command_prints_loadable_toml(tmp_path, capsys):
    assert main(["config"]) == 0
    p = tmp_path / "out.toml"
    p.write_text(capsys.readouterr().out)
    assert load_config(p) == Config()


def test_override_unknown_key():
    with pytest.raises(ConfigError, match="pso.nothing"):
        Config().override({"pso.nothing": 1})
