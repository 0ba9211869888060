"""The VLM module: tokens equal the model's own base-tile features; generation; round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.core.errors import InputError
from pipeline.stages import make_tiny_vlm as tiny_vlm
from pipeline.vlm import tiny
from pipeline.vlm.checkpoints import is_local, model_identity
from pipeline.vlm.configs import known_config, vision_flops
from pipeline.vlm.model import IMAGE_TOKEN, VLM


@pytest.fixture(scope="module")
def model(tiny_dir: Path) -> VLM:
    return VLM.load(str(tiny_dir), device="cpu")


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (3, 384, 384, 3), dtype=np.uint8)


def test_normalise_matches_the_processor(tiny_dir: Path, model: VLM, frames: np.ndarray):
    from transformers import AutoProcessor

    processor = AutoProcessor.from_pretrained(tiny_dir)
    pixels = processor.image_processor([Image.fromarray(f) for f in frames], return_tensors="pt")[
        "pixel_values"
    ]
    base_tiles = pixels[:, 0]  # [n, 3, 384, 384]: the whole frame, squash-resized
    assert torch.allclose(model.normalise(frames), base_tiles, atol=1e-6)


def test_tokens_equal_get_image_features_base_tile(
    tiny_dir: Path, model: VLM, frames: np.ndarray
):
    from transformers import AutoProcessor

    processor = AutoProcessor.from_pretrained(tiny_dir)
    inputs = processor.image_processor([Image.fromarray(f) for f in frames], return_tensors="pt")
    with torch.inference_mode():
        feats = model.model.get_image_features(
            pixel_values=inputs["pixel_values"],
            image_sizes=inputs["image_sizes"],
            vision_feature_layer=model.vision_feature_layer,
            vision_feature_select_strategy=model.select_strategy,
        ).pooler_output
        ours = model.image_tokens(frames)
        # The wrong state: SigLIP's post-layernorm `last_hidden_state`, then the projector.
        inner = model.model.model
        wrong = inner.multi_modal_projector(
            inner.vision_tower(model.normalise(frames)).last_hidden_state
        )
    assert ours.shape == (3, 729, model.hidden_size)
    for i in range(3):
        assert len(feats[i]) > 729  # base tile, then the anyres grid with newlines
        assert torch.allclose(ours[i], feats[i][:729], atol=1e-5, rtol=1e-5)
        assert (wrong[i] - feats[i][:729]).abs().max() > 1e-3


def test_batching_does_not_change_tokens(model: VLM, frames: np.ndarray):
    batched = model.image_tokens(frames)
    single = torch.cat([model.image_tokens(frames[i : i + 1]) for i in range(len(frames))])
    assert torch.allclose(batched, single, atol=1e-5)


def test_generation_with_injected_embeddings_returns_text(model: VLM, frames: np.ndarray):
    visual = model.image_tokens(frames[:2])
    prompt = model.chat_prompt("What color is the chair?", n_images=2)
    embeds = model.prompt_embeddings(prompt, visual)
    n_ids = len(model.tokenizer(prompt, add_special_tokens=False)["input_ids"])
    assert embeds.shape == (n_ids - 2 + 2 * 729, model.hidden_size)
    at = prompt.index(IMAGE_TOKEN)
    n_before = len(model.tokenizer(prompt[:at], add_special_tokens=False)["input_ids"])
    assert torch.equal(embeds[n_before : n_before + 729], visual[0])
    assert torch.equal(embeds[n_before + 729 : n_before + 1458], visual[1])
    text = model.generate(prompt, visual, max_new_tokens=6, min_new_tokens=2)
    assert isinstance(text, str) and text
    with pytest.raises(ValueError, match="2 image placeholders but 1"):
        model.prompt_embeddings(prompt, visual[:1])


def test_chat_template_is_chatml(model: VLM):
    messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "\nhi"}]}]
    text = model.tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    assert text == model.chat_prompt("hi", n_images=1)


def test_tiny_model_is_deterministic_and_round_trips(
    tmp_path: Path, corpus: Path, tiny_dir: Path, model: VLM
):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    again = tiny_vlm.run(tiny_vlm.TinyVLMParams(), corpus, tmp_path / "again")
    names = sorted(p.name for p in tiny_dir.iterdir())
    assert names == sorted(p.name for p in again.iterdir())
    assert "model.safetensors" in names and "config.json" in names
    for name in names:
        assert (tiny_dir / name).read_bytes() == (again / name).read_bytes(), name

    built, _ = tiny.build(tiny.TinyVLMParams(), tiny_vlm.corpus_texts(corpus))
    auto = AutoModelForImageTextToText.from_pretrained(tiny_dir).eval()
    processor = AutoProcessor.from_pretrained(tiny_dir)
    image = Image.fromarray(np.full((300, 400, 3), 90, np.uint8))
    inputs = processor(
        images=image, text=model.chat_prompt("Where is the lamp?", 1), return_tensors="pt"
    )
    assert (inputs["input_ids"] == model.image_token_id).sum() > 729  # expanded by anyres
    with torch.inference_mode():
        logits = [m(**inputs).logits for m in (built.eval(), model.model, auto)]
    assert torch.equal(logits[0], logits[1]) and torch.equal(logits[1], logits[2])


def test_tiny_grid_must_be_27(corpus: Path, tmp_path: Path):
    with pytest.raises(InputError, match="must be 27"):
        tiny_vlm.run(tiny_vlm.TinyVLMParams(image_size=224), corpus, tmp_path / "m")
    assert not (tmp_path / "m").exists()


def test_corpus_reads_question_and_answer_text_from_json(tmp_path: Path):
    (tmp_path / "scanqa.json").write_text(
        json.dumps(
            [
                {
                    "scene_id": "scene0000_00",
                    "question_id": "q0",
                    "question": "What is on the bed?",
                    "answers": ["a pillow", "pillow"],
                }
            ]
        )
    )
    (tmp_path / "sqa.json").write_text(
        json.dumps({"questions": [{"situation": "I sit on the sofa.", "question": "Is it dark?"}]})
    )
    texts = tiny_vlm.corpus_texts(tmp_path)
    assert sorted(texts) == sorted(
        ["What is on the bed?", "a pillow", "pillow", "I sit on the sofa.", "Is it dark?"]
    )
    with pytest.raises(InputError, match="no question or answer text"):
        (tmp_path / "empty").mkdir()
        tiny_vlm.corpus_texts(tmp_path / "empty")


def test_missing_or_foreign_model_dirs_are_one_line_errors(tmp_path: Path):
    with pytest.raises(InputError, match="model directory not found") as err:
        VLM.load(str(tmp_path / "nope"))
    assert "\n" not in str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no config.json"):
        VLM.load(str(tmp_path / "empty"))
    bert = tmp_path / "bert"
    bert.mkdir()
    (bert / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(InputError, match="not a LLaVA-OneVision checkpoint") as err:
        VLM.load(str(bert))
    assert "\n" not in str(err.value)


def test_a_checkpoint_without_weights_is_an_input_error(tiny_dir: Path, tmp_path: Path):
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("config.json", "processor_config.json", "tokenizer.json", "tokenizer_config.json"):
        (broken / name).write_bytes((tiny_dir / name).read_bytes())
    with pytest.raises(InputError, match="cannot load"):
        VLM.load(str(broken))


def test_hub_ids_and_paths():
    assert not is_local("llava-hf/llava-onevision-qwen2-7b-ov-hf")
    assert is_local("data/models/tiny-llava-ov")
    assert is_local("./tiny")
    assert model_identity("llava-hf/x", "abc") == "hub:llava-hf/x@abc"


def test_known_configs_have_the_real_geometry():
    for size, dim in (("0.5b", 896), ("7b", 3584)):
        cfg = known_config(size)
        assert cfg.vision_config.image_size // cfg.vision_config.patch_size == 27
        assert cfg.text_config.hidden_size == dim
        assert cfg.vision_feature_layer == -1 and cfg.vision_feature_select_strategy == "full"
    assert vision_flops(known_config("7b")) > vision_flops(known_config("0.5b"))


def test_bf16_forward_is_close_to_float32(tiny_dir: Path, model: VLM, frames: np.ndarray):
    half = VLM.load(str(tiny_dir), dtype="bfloat16")
    assert half.dtype == torch.bfloat16
    ref = model.image_tokens(frames[:1])
    got = half.image_tokens(frames[:1]).float()
    assert (got - ref).abs().max() < 0.05 * ref.abs().max()
