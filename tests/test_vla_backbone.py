"""The frozen pi0 backbone (tarc_vla.backbone.pi0) on the tiny lerobot pi0 (tarc_vla.backbone.tiny), offline.

Observations are synthetic batches in the format LiberoVecEnv returns (the env itself is tested in
test_vla_env.py); the model, processors, tokenizer and sampler are lerobot's real ones.
"""

import pytest
import torch

from tarc_vla.backbone.pi0 import DEFAULT_BASE, BackboneLoadError, Pi0Backbone
from tarc_vla.backbone.tiny import LIBERO_IMAGE_KEYS, save_tiny_pi0

TASK = "pick up the cream cheese and put it in the tray"


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return Pi0Backbone.load("tiny")


def make_obs(batch: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.rand(batch, 3, 256, 256, generator=g) for k in LIBERO_IMAGE_KEYS}
    obs["observation.state"] = torch.randn(batch, 8, generator=g)
    obs["task"] = [TASK] * batch
    return obs


def test_shapes_and_frozen(tiny):
    assert (tiny.chunk_size, tiny.noise_dim, tiny.action_dim) == (50, 32, 7)
    assert not tiny.policy.training
    assert all(not p.requires_grad for p in tiny.policy.parameters())
    out = tiny.sample_chunk(make_obs(2), torch.zeros(2, 32))
    assert out.shape == (2, 50, 7) and out.dtype == torch.float32 and out.device.type == "cpu"
    assert torch.isfinite(out).all()


def test_same_noise_same_chunk_and_noise_matters(tiny):
    obs = make_obs(3)
    noise = torch.randn(3, 32, generator=torch.Generator().manual_seed(1))
    a = tiny.sample_chunk(obs, noise)
    b = tiny.sample_chunk(obs, noise.clone())
    assert torch.equal(a, b)
    c = tiny.sample_chunk(obs, noise + 1.0)
    assert (a - c).abs().max() > 1e-3  # the steering action really steers pi0


def test_tiled_noise_equals_explicit_full_noise(tiny):
    obs = make_obs(2, seed=3)
    noise = torch.randn(2, 32, generator=torch.Generator().manual_seed(2))
    tiled = tiny.sample_chunk(obs, noise)
    full = tiny.sample_chunk(obs, noise[:, None, :].repeat(1, 50, 1))
    assert torch.equal(tiled, full)
    iid = tiny.sample_chunk(obs, torch.randn(2, 50, 32, generator=torch.Generator().manual_seed(2)))
    assert iid.shape == (2, 50, 7) and not torch.equal(iid, tiled)


def test_batch_rows_are_independent(tiny):
    """Row i of a batched pass equals the single-sample pass: batching envs changes nothing."""
    obs = make_obs(3, seed=5)
    noise = torch.randn(3, 32, generator=torch.Generator().manual_seed(5))
    batched = tiny.sample_chunk(obs, noise)
    one = {k: (v[1:2] if torch.is_tensor(v) else v[1:2]) for k, v in obs.items()}
    assert torch.allclose(tiny.sample_chunk(one, noise[1:2])[0], batched[1], atol=1e-5)


def test_calls_and_samples_counted(tiny):
    c0, s0 = tiny.calls, tiny.samples
    tiny.sample_chunk(make_obs(4), torch.zeros(4, 32))
    tiny.sample_chunk(make_obs(1), torch.zeros(1, 32))
    assert (tiny.calls - c0, tiny.samples - s0) == (2, 5)


def test_bad_noise_shape_is_one_line(tiny):
    with pytest.raises(ValueError) as err:
        tiny.sample_chunk(make_obs(2), torch.zeros(2, 7))
    assert "\n" not in str(err.value) and "[2, 32]" in str(err.value)


def test_prefix_features(tiny):
    obs = make_obs(2)
    f = tiny.prefix_features(obs)
    assert f.shape == (2, tiny.feature_dim) and torch.isfinite(f).all()
    assert torch.equal(f, tiny.prefix_features(obs))
    other = dict(obs, task=["open the top drawer of the cabinet"] * 2)
    assert not torch.allclose(f, tiny.prefix_features(other))  # the instruction reaches the feature


def test_saved_folder_loads_identically(tmp_path, tiny):
    """A tiny model saved in lerobot's layout loads back (also from a checkpoint's pretrained_model/)."""
    save_tiny_pi0(tmp_path / "ckpt" / "pretrained_model", seed=0)
    assert (tmp_path / "ckpt" / "pretrained_model" / "model.safetensors").is_file()
    loaded = Pi0Backbone.load(str(tmp_path / "ckpt"))
    obs, noise = make_obs(2, seed=7), torch.randn(2, 32, generator=torch.Generator().manual_seed(7))
    assert torch.equal(loaded.sample_chunk(obs, noise), tiny.sample_chunk(obs, noise))
    other_seed = Pi0Backbone.load("tiny", seed=1)
    assert not torch.equal(other_seed.sample_chunk(obs, noise), tiny.sample_chunk(obs, noise))


def test_bfloat16_tiny_runs():
    bb = Pi0Backbone.load("tiny", dtype="bfloat16")
    out = bb.sample_chunk(make_obs(1), torch.zeros(1, 32))
    assert out.dtype == torch.float32 and torch.isfinite(out).all()


@pytest.mark.parametrize("base, fragment", [
    ("/no/such/pi0_folder", "does not exist"),
    ("not a hub id!", "neither 'tiny'"),
])
def test_bad_base_is_one_line(base, fragment):
    with pytest.raises(BackboneLoadError) as err:
        Pi0Backbone.load(base)
    assert "\n" not in str(err.value) and fragment in str(err.value)


def test_folder_without_checkpoint_is_one_line(tmp_path):
    with pytest.raises(BackboneLoadError) as err:
        Pi0Backbone.load(str(tmp_path))
    assert "\n" not in str(err.value) and "config.json" in str(err.value)


def test_default_base_offline_fails_fast_with_hint(monkeypatch, tmp_path):
    """The default is the real Hub checkpoint; with the Hub unreachable the error names the way out."""
    assert DEFAULT_BASE == "lerobot/pi0_libero_finetuned"
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path))  # nothing cached
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")  # a closed local port: refused at once
    with pytest.raises(BackboneLoadError) as err:
        Pi0Backbone.load(DEFAULT_BASE)
    msg = str(err.value)
    assert "\n" not in msg and DEFAULT_BASE in msg and "--base tiny" in msg


def test_bad_dtype():
    with pytest.raises(BackboneLoadError, match="float16"):
        Pi0Backbone.load("tiny", dtype="float16")


def test_checkpoint_with_other_camera_names(tmp_path, tiny):
    """A checkpoint whose image features carry other names gets the env's cameras by position."""
    import json

    save_tiny_pi0(tmp_path, seed=0)
    cfg = json.loads((tmp_path / "config.json").read_text())
    names = {"observation.images.image": "observation.images.base_0_rgb",
             "observation.images.image2": "observation.images.left_wrist_0_rgb"}
    cfg["input_features"] = {names.get(k, k): v for k, v in cfg["input_features"].items()}
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    renamed = Pi0Backbone.load(str(tmp_path))
    assert renamed.image_keys == list(names.values())
    obs, noise = make_obs(2, seed=9), torch.randn(2, 32, generator=torch.Generator().manual_seed(9))
    assert torch.equal(renamed.sample_chunk(obs, noise), tiny.sample_chunk(obs, noise))
