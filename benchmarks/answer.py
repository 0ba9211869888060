"""Answering speed: questions/s and prompt prefill time for 1 and 44 visual blocks.

CPU: the tiny demo model (`--tiny DIR`). GPU (when present): randomly initialised models
of the real 0.5B and 7B configs. Two comparisons, each measured in the same run and shown
as a speed-up ratio:

- one question, greedy decoding with the KV cache on (ours, and the released code, whose
  `generate` on `inputs_embeds` keeps the cache) against off (our uncached reference loop,
  the tests' oracle: the ratio is what the cache is worth, not a gain over the released
  code);
- one scene's questions in batches, its prompt up to the last visual block prefilled once
  and reused (ours, the answer stage) against prefilled with every batch (as the released
  code does, one question at a time): this ratio is the gain over the released decoding.

    python -m benchmarks.answer --tiny data/models/tiny-llava-ov [--sizes 0.5b 7b]
"""

from __future__ import annotations

import argparse
import time

import torch

from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.vlm.configs import known_config, random_model
from pipeline.vlm.model import VLM
from pipeline.vlm.prompting import question_embeddings, split_blocks

QUESTION = "What color is the chair next to the table?"
SCENE_QUESTIONS = [f"{QUESTION} Is object {i} on its left?" for i in range(8)]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def measure(vlm: VLM, n_blocks: int, new_tokens: int) -> dict:
    """Prompt tokens, prefill seconds (one forward) and questions/s with the cache on and off."""
    blocks = split_blocks(torch.randn(n_blocks * TOKENS_PER_BLOCK, vlm.hidden_size))
    embeds = question_embeddings(vlm, QUESTION, blocks)
    with torch.inference_mode():
        vlm.model(inputs_embeds=embeds[None])  # warm-up
        _sync(vlm.device)
        start = time.perf_counter()
        vlm.model(inputs_embeds=embeds[None])
        _sync(vlm.device)
        prefill = time.perf_counter() - start
    speed = {}
    for use_cache in (True, False):
        start = time.perf_counter()
        vlm.generate_from_embeddings(
            [embeds], new_tokens, use_cache=use_cache, min_new_tokens=new_tokens
        )
        _sync(vlm.device)
        speed[use_cache] = 1 / (time.perf_counter() - start)
    return {"tokens": len(embeds), "prefill_s": prefill, "on": speed[True], "off": speed[False]}


def measure_scene(vlm: VLM, n_blocks: int, new_tokens: int, batch: int) -> dict:
    """Questions/s over one scene's questions: the visual prefix prefilled once, or per batch."""
    blocks = split_blocks(torch.randn(n_blocks * TOKENS_PER_BLOCK, vlm.hidden_size))
    embeds = [question_embeddings(vlm, q, blocks) for q in SCENE_QUESTIONS]
    speed = {}
    for reuse in (True, False):
        _sync(vlm.device)
        start = time.perf_counter()
        prefix = vlm.prefill(embeds[0][: vlm.visual_prefix_length(blocks)]) if reuse else None
        for i in range(0, len(embeds), batch):
            vlm.generate_from_embeddings(
                embeds[i : i + batch], new_tokens, min_new_tokens=new_tokens, prefix=prefix
            )
        _sync(vlm.device)
        speed[reuse] = len(embeds) / (time.perf_counter() - start)
    return {"reused": speed[True], "per_batch": speed[False]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", default="data/models/tiny-llava-ov")
    parser.add_argument("--blocks", type=int, nargs="+", default=[1, 44])
    parser.add_argument("--new-tokens", type=int, default=8)
    parser.add_argument("--sizes", nargs="*", default=["0.5b", "7b"])
    parser.add_argument("--batch", type=int, default=4, help="questions per generate call")
    args = parser.parse_args()
    rows, scene_rows = [], []
    tiny = VLM.load(args.tiny, device="cpu")
    for n in args.blocks:
        rows.append(("tiny", "cpu", n, measure(tiny, n, args.new_tokens)))
        scene_rows.append(("tiny", "cpu", n, measure_scene(tiny, n, args.new_tokens, args.batch)))
    if torch.cuda.is_available():
        device = torch.device("cuda")
        for size in args.sizes:
            config = known_config(size)
            model = random_model(config, seed=0, dtype=torch.bfloat16, device=device)
            big = VLM(model, tiny.tokenizer, tiny.normalisation, name=f"random-{size}")
            big.image_token_id = tiny.image_token_id  # the tiny tokenizer's placeholder id
            for n in args.blocks:
                rows.append((size, "cuda", n, measure(big, n, args.new_tokens)))
                scene = measure_scene(big, n, args.new_tokens, args.batch)
                scene_rows.append((size, "cuda", n, scene))
            del model, big
            torch.cuda.empty_cache()
    print(f"{args.new_tokens} new tokens per question, batch 1")
    print("| model | device | blocks | prompt tokens | prefill s "
          "| questions/s, KV cache on | off | on / off |")
    print("|---|---|---|---|---|---|---|---|")
    for name, dev, n, r in rows:
        print(
            f"| {name} | {dev} | {n} | {r['tokens']} | {r['prefill_s']:.3f} | "
            f"{r['on']:.3f} | {r['off']:.3f} | {r['on'] / r['off']:.1f}x |"
        )
    print(f"\n{len(SCENE_QUESTIONS)} questions of one scene, batch {args.batch}, KV cache on")
    print("| model | device | blocks | questions/s, prefix prefilled once | per batch | ratio |")
    print("|---|---|---|---|---|---|")
    for name, dev, n, r in scene_rows:
        print(
            f"| {name} | {dev} | {n} | {r['reused']:.3f} | {r['per_batch']:.3f} | "
            f"{r['reused'] / r['per_batch']:.1f}x |"
        )


if __name__ == "__main__":
    main()
