"""import-checkpoint: the full-size released key lists map one to one, the released
autoencoder's outputs are reproduced through the loader later stages use, unsafe pickles
and foreign keys are refused with one line and nothing written."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest
import torch
from released_weights import (
    FIXTURES,
    autoencoder_keys,
    lightning_checkpoint,
    released_keys,
    rule_state,
    small_encoder_keys,
    torch21_lightning_checkpoint,
)
from safetensors.torch import load_file
from typer.testing import CliRunner

from pipeline.artifacts.released import NO_CHECKPOINT, ReleasedParams
from pipeline.autoencoder.model import load_autoencoder
from pipeline.autoencoder.released import convert_autoencoder
from pipeline.cli import app
from pipeline.core.errors import InputError
from pipeline.core.params import from_mapping
from pipeline.core.weights import Inert, load_torch_pickle
from pipeline.freesplat.released_checkpoint import DROPPED, convert_splattalk
from pipeline.stages import import_checkpoint

TOL = dict(rtol=1e-4, atol=1e-4)


def shaped(shapes: dict[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    """Zero tensors of the listed shapes (the key mapping looks at names and shapes only)."""
    return {k: torch.zeros(s, dtype=torch.int64 if k.endswith("tracked") else torch.float32)
            for k, s in shapes.items()}  # fmt: skip


def encoder_state() -> dict[str, torch.Tensor]:
    """The full-size released encoder keys: zeros, and the three constants as built."""
    shapes = released_keys("encoder")
    constants = [k for k in shapes if k.endswith(("ramp_1d11", "pix_coords_13N", "projector.eps"))]
    return {**shaped(shapes), **rule_state({k: shapes[k] for k in constants})}


def test_full_size_encoder_keys_map_one_to_one(tmp_path: Path):
    shapes = released_keys("encoder")
    state = encoder_state()
    cfg, ours = convert_splattalk(tmp_path / "x.ckpt", {"state_dict": state})
    assert (cfg.num_planes, cfg.depth_candidates, cfg.latent_dim, cfg.code_dim) == (
        128,
        128,
        64,
        256,
    )
    dropped = [k for k in shapes if k[8:] not in ours]
    assert len(ours) + len(dropped) == 1159
    assert all(f"encoder.{k}" in shapes for k in ours)  # ours = released minus `encoder.`
    assert len(dropped) == 4 + 4 * 2 + 3  # weight_embedding, 4 unused skips, 3 constants
    assert sum(v.numel() for v in ours.values()) + sum(
        torch.Size(shapes[k]).numel() for k in dropped
    ) == sum(
        torch.Size(v).numel() for v in shapes.values()
    )  # the README's parameter + buffer count


def test_full_size_autoencoder_keys_map_one_to_one(tmp_path: Path):
    config, ours = convert_autoencoder(tmp_path / "x.pth", shaped(released_keys("autoencoder")))
    assert (config.in_dim, config.encoder_dims, config.decoder_dims) == (
        3584,
        (2048, 1024, 512, 256),
        (512, 1024, 2048),
    )
    assert len(ours) == 31
    total = sum(torch.Size(v).numel() for v in released_keys("autoencoder").values())
    assert sum(v.numel() for v in ours.values()) == total


def test_released_autoencoder_outputs(tmp_path: Path):
    """The small released autoencoder, imported, loaded by `load_autoencoder` (select-tokens',
    answer's loader), reproduces encode, decode, forward and decode of raw codes."""
    shapes = autoencoder_keys(64, [48, 40, 32, 16], [32, 40, 48])
    torch.save(rule_state(shapes), tmp_path / "best_ckpt.pth")
    config, state = convert_autoencoder(
        tmp_path / "best_ckpt.pth", load_torch_pickle(tmp_path / "best_ckpt.pth")
    )
    from pipeline.autoencoder.model import Autoencoder, save_autoencoder

    model = Autoencoder(config)
    model.load_state_dict(state, strict=True)
    save_autoencoder(model, tmp_path / "ae")
    ae = load_autoencoder(tmp_path / "ae")
    x = load_file(FIXTURES / "autoencoder_small" / "inputs.safetensors")
    ref = load_file(FIXTURES / "autoencoder_small" / "outputs.safetensors")
    with torch.no_grad():
        codes = ae.encode(x["x"])
        torch.testing.assert_close(codes, ref["codes"], **TOL)
        torch.testing.assert_close(codes.norm(dim=-1), ref["codes_norm"], **TOL)
        torch.testing.assert_close(ae.decode(codes), ref["recon"], **TOL)
        torch.testing.assert_close(ae(x["x"])[1], ref["forward"], **TOL)
        torch.testing.assert_close(ae.decode(x["y_raw"]), ref["decode_y_raw"], **TOL)


class Boom:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


class Eval:
    def __reduce__(self):
        return (eval, ("__import__('os').system('touch pwned')",))


class Module:  # `__import__("os")` when unpickled
    def __reduce__(self):
        return (__import__, ("os",))


class LiveSystem:  # `getattr(<the os module>, "system")` when unpickled
    def __reduce__(self):
        return (getattr, (Module(), "system"))

    def __call__(self, *args):  # pickle asks a reduce function to be callable; never called
        raise AssertionError("called")


class Getattr:  # the result of `builtins.getattr` on a live object, called
    def __reduce__(self):
        return (LiveSystem(), ("touch pwned",))


@pytest.mark.parametrize("payload", [Boom(), Eval(), Getattr()], ids=["system", "eval", "getattr"])
def test_a_payload_stays_inert_and_nothing_is_written(tmp_path: Path, monkeypatch, payload):
    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "bad.ckpt"
    torch.save(torch21_lightning_checkpoint({"encoder.x": torch.ones(2)}, payload), bad)
    loaded = load_torch_pickle(bad)
    assert isinstance(loaded["hyper_parameters"]["cfg"], Inert)
    plain = tmp_path / "plain.pth"
    with plain.open("wb") as f:  # a plain pickle (no torch zip): the legacy reader, same gate
        pickle.dump({"x": payload}, f)
    out = CliRunner().invoke(app, ["import-checkpoint", "--splattalk", str(bad), "--autoencoder",
                                   str(plain), "--out-splat", str(tmp_path / "splat"),
                                   "--out-ae", str(tmp_path / "ae")])  # fmt: skip
    assert out.exit_code == 2 and len(out.output.strip().splitlines()) == 1, out.output
    assert not (tmp_path / "splat").exists() and not (tmp_path / "ae").exists()
    assert not (tmp_path / "pwned").exists()


def test_lightning_entries_load_as_data(tmp_path: Path):
    path = tmp_path / "x.ckpt"
    torch.save(lightning_checkpoint({"encoder.a": torch.ones(2)}), path)
    assert load_torch_pickle(path)["global_step"] == 44700


def test_a_torch_21_lightning_checkpoint_imports_and_its_payload_never_runs(
    tmp_path: Path, monkeypatch
):
    """As torch 2.1.2 + Lightning wrote it (the scheduler object, its bound method and the
    optimizer class pickled), with a payload beside: `torch.load(weights_only=True)` refuses
    the file; import-checkpoint keeps its tensors and runs nothing."""
    from freesplat.test_released import small_ae_checkpoint

    monkeypatch.chdir(tmp_path)
    state = rule_state(small_encoder_keys(2))
    ckpt = tmp_path / "epoch=75-step=44700.ckpt"
    torch.save(torch21_lightning_checkpoint(state, Boom()), ckpt)
    with pytest.raises(pickle.UnpicklingError):
        torch.load(ckpt, weights_only=True)
    params = import_checkpoint.ImportCheckpointParams(2, depth_multiplier=0.06)
    import_checkpoint.run(params, ckpt, small_ae_checkpoint(tmp_path / "best_ckpt.pth"),
                          tmp_path / "splat", tmp_path / "ae")  # fmt: skip
    assert not (tmp_path / "pwned").exists()
    written = load_file(tmp_path / "splat" / "model.safetensors")
    kept = [k for k in state if k.removeprefix("encoder.") in written]
    assert kept and all(torch.equal(written[k.removeprefix("encoder.")], state[k]) for k in kept)


def test_foreign_keys_are_one_line_with_counts(tmp_path: Path):
    state = {k: v for k, v in encoder_state().items() if "gru.mlp_r" not in k}
    state["decoder.extra.weight"] = torch.zeros(3)
    with pytest.raises(InputError) as err:
        convert_splattalk(tmp_path / "x.ckpt", {"state_dict": state})
    text = str(err.value)
    assert "\n" not in text and "4 missing (gru.mlp_r.0.weight" in text and "1 unexpected" in text
    assert DROPPED  # the documented drop list is what the mapping skips


def test_code_widths_must_agree(tmp_path: Path):
    ae = tmp_path / "ae.pth"
    torch.save(shaped(released_keys("autoencoder")), ae)
    small = {k: v for k, v in shaped(released_keys("encoder")).items()}
    small["encoder.to_gaussians.1.weight"] = torch.zeros(2 + 7 + 27 + 8, 64)
    small["encoder.to_gaussians.1.bias"] = torch.zeros(2 + 7 + 27 + 8)
    small["encoder.cost_volume.linear_ramp_1d11"] = torch.linspace(0, 1, 128).reshape(1, -1, 1, 1)
    small["encoder.cost_volume.backprojector.pix_coords_13N"] = torch.full((1, 3, 64), 1.5)
    small["encoder.cost_volume.backprojector.pix_coords_13N"][0, 2] = 1
    small["encoder.cost_volume.projector.eps"] = torch.full((1, 1, 1), 1e-8)
    ckpt = tmp_path / "x.ckpt"
    torch.save({"state_dict": small}, ckpt)
    with pytest.raises(InputError, match="codes are 256-d, the 3D model's are 8-d"):
        import_checkpoint.run(
            import_checkpoint.ImportCheckpointParams(),
            ckpt,
            ae,
            tmp_path / "splat",
            tmp_path / "ae",
        )
    assert not (tmp_path / "splat").exists()


def test_released_params_placeholder_and_the_3d_model_alone(tmp_path: Path):
    where = "params.yaml [released]"
    default = from_mapping(ReleasedParams, {}, where)
    assert default.splattalk is None and default.autoencoder is None
    assert (Path(__file__).parents[1] / NO_CHECKPOINT).is_file()  # the DAG's dep when training
    both = {"splattalk_ckpt": "released/a.ckpt", "autoencoder_pth": "released/b.pth"}
    assert from_mapping(ReleasedParams, both, where).splattalk == Path("released/a.ckpt")
    assert from_mapping(ReleasedParams, {"autoencoder_pth": "b.pth"}, where).splattalk is None
    with pytest.raises(InputError, match=r"\[released\]: splattalk_ckpt needs autoencoder_pth"):
        from_mapping(ReleasedParams, {"splattalk_ckpt": "released/a.ckpt"}, where)
