"""Prompt and visual-block assembly for answering (and fine-tuning) with 3D tokens.

A scene's visual tokens [N, D] come from its selected rows (`data/selected/<scene>.parquet`)
in the order the sampler handed them over: per-Gaussian codes decoded by the autoencoder,
or, for the `frames` baseline, the raw 2D tokens (id = frame x 729 + token). They are cut
into blocks of 729 and block k replaces the k-th `<image>` of LLaVA-OneVision's ChatML
prompt (docs/answering.md):

    <|im_start|>system\\nYou are a helpful assistant.<|im_end|>\\n
    <|im_start|>user\\n<image>...<image>\\n{situation} {question}\\n{instruction}<|im_end|>\\n
    <|im_start|>assistant\\n

With no blocks (the blind baseline) the user turn is the text alone, or, with the blind
prompt `newline` (as released: zero placeholders, then the newline), "\\n" and the text.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.gaussians import read_parquet
from pipeline.artifacts.qa import Question
from pipeline.artifacts.scene_files import scene_path
from pipeline.artifacts.selected import FRAMES, Selected, read_selected
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK, open_tokens
from pipeline.artifacts.zarr_groups import read
from pipeline.core.errors import InputError
from pipeline.vlm.model import VLM

IGNORE = -100  # label of positions without loss (the prompt, padding)
BLIND_PROMPTS = ("question", "newline")  # the user turn without visual tokens: text | "\n" text

Decode = Callable[[torch.Tensor], torch.Tensor]  # codes [N, C] -> tokens [N, D]


@dataclasses.dataclass(frozen=True)
class SceneInputs:
    """The cached artifacts a scene's visual tokens are built from (docs/design.md's folders)."""

    selected: Path = Path("data/selected")  # <scene>.parquet: ids in the sampler's order
    gaussians: Path = Path("data/gaussians")  # <scene>.parquet: the codes to decode
    ae: Path = Path("data/ae")  # the autoencoder that decodes them
    tokens: Path = Path("data/tokens")  # <scene>.zarr: the frames baseline's raw tokens


def user_text(question: Question, instruction: str = "") -> str:
    """The text after the image placeholders: situation and question, then the instruction."""
    return f"{question.text}\n{instruction}" if instruction else question.text


def split_blocks(tokens: torch.Tensor, size: int = TOKENS_PER_BLOCK) -> list[torch.Tensor]:
    """[N, D] -> consecutive blocks [size, D] (the last one shorter when N is not a multiple)."""
    return list(torch.split(tokens, size, dim=0))


def question_embeddings(
    vlm: VLM, text: str, blocks: Sequence[torch.Tensor], blind_prompt: str = "question"
) -> torch.Tensor:
    """[L, D]: the chat prompt with one `<image>` per block, each replaced by its block;
    without blocks, `blind_prompt` `newline` puts "\\n" before the text (module docstring)."""
    if not blocks and blind_prompt == "newline":
        text = "\n" + text
    return vlm.prompt_embeddings(vlm.chat_prompt(text, len(blocks)), blocks)


def training_example(
    vlm: VLM, text: str, blocks: Sequence[torch.Tensor], answer: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """(embeddings [L, D], labels [L]): the prompt, then the answer and `<|im_end|>`.

    Labels are the answer's token ids and IGNORE elsewhere, so the loss is on the answer only.
    """
    prompt = question_embeddings(vlm, text, blocks)
    ids = vlm.tokenizer(answer + "<|im_end|>", add_special_tokens=False)["input_ids"]
    ids_t = torch.tensor(ids, device=vlm.device)
    embeds = torch.cat([prompt, vlm.model.get_input_embeddings()(ids_t)], dim=0)
    labels = torch.cat([torch.full((len(prompt),), IGNORE, device=vlm.device), ids_t])
    return embeds, labels


def pad_right(
    examples: Sequence[tuple[torch.Tensor, torch.Tensor]],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A training batch: (embeddings [B, L, D], attention mask [B, L], labels [B, L])."""
    longest = max(len(e) for e, _ in examples)
    first = examples[0][0]
    embeds = first.new_zeros(len(examples), longest, first.shape[-1])
    mask = torch.zeros(len(examples), longest, dtype=torch.long, device=first.device)
    labels = torch.full((len(examples), longest), IGNORE, device=first.device)
    for row, (e, lab) in enumerate(examples):
        embeds[row, : len(e)] = e
        mask[row, : len(e)] = 1
        labels[row, : len(e)] = lab
    return embeds, mask, labels


# --------------------------------------------------------------------------------------------
# A scene's visual tokens from the cached artifacts


def gaussians_path(gaussians_dir: Path, scene: str) -> Path:
    """`<gaussians_dir>/<scene>.parquet`; a clear error when the scene was never processed."""
    path = scene_path(gaussians_dir, scene, ".parquet")
    if not path.is_file():
        raise InputError(path, f"scene {scene} has no processed Gaussians (run export-gaussians)")
    return path


def check_rows(where: Path, rows: np.ndarray, n: int) -> None:
    """Selected Gaussian rows lie in [0, n): ids of another scene's Gaussians are an error."""
    if len(rows) and (rows.min() < 0 or rows.max() >= n):
        bad = rows.min() if rows.min() < 0 else rows.max()
        raise InputError(where, f"selected ids reach row {bad} of {n} Gaussians")


def decoded_codes(
    path: Path, rows: np.ndarray, decode: Decode, device: torch.device
) -> torch.Tensor:
    """The codes of Gaussians `rows` (in that order) decoded to tokens [len(rows), D].

    A non-finite code would turn the LLM's input into NaN (an empty answer): an error."""
    codes = read_parquet(path, ["codes"])["codes"]
    check_rows(path, rows, len(codes))
    used = codes[rows]
    bad = int((~np.isfinite(used)).any(axis=1).sum())
    if bad:
        raise InputError(path, f"{bad} of the {len(rows)} codes used are not finite (NaN or inf)")
    with torch.no_grad():  # not inference_mode: fine-tuning builds on these tensors
        return decode(torch.from_numpy(used).to(device)).float()


def frame_tokens(store_path: Path, ids: np.ndarray, dim: int) -> torch.Tensor:
    """The frames baseline: token store rows id // 729, columns id % 729 -> [N, D] float32."""
    store = open_tokens(store_path, dim=dim)
    frames, cols = np.divmod(ids, TOKENS_PER_BLOCK)
    if len(ids) and (ids.min() < 0 or frames.max() >= store.tokens.shape[0]):
        raise InputError(store_path, f"selected ids reach frame {frames.max()} of the store")
    wanted, inverse = np.unique(frames, return_inverse=True)
    rows = read(store.tokens, (wanted, slice(None), slice(None)), store_path, orthogonal=True)
    return torch.from_numpy(np.asarray(rows[inverse, cols], dtype=np.float32))


@dataclasses.dataclass(frozen=True)
class VisualSources:
    """Where a scene's visual tokens are read from; `decode` maps codes to the LLM's D."""

    selected_dir: Path
    gaussians_dir: Path
    tokens_dir: Path
    decode: Decode
    dim: int

    def selected(self, scene: str) -> Selected:
        return read_selected(Path(self.selected_dir) / f"{scene}.parquet")

    def check(self, scene: str) -> None:
        """A one-line error now, before any model runs, if `scene` lacks an input."""
        chosen = self.selected(scene)
        if chosen.sampler == FRAMES:
            open_tokens(Path(self.tokens_dir) / f"{scene}.zarr", dim=self.dim)
        else:
            gaussians_path(self.gaussians_dir, scene)

    def blocks(self, scene: str, device: torch.device) -> list[torch.Tensor]:
        """The scene's n_blocks visual blocks [729, D], in the selected order."""
        chosen = self.selected(scene)
        if chosen.sampler == FRAMES:
            tokens = frame_tokens(Path(self.tokens_dir) / f"{scene}.zarr", chosen.ids, self.dim)
        else:
            path = gaussians_path(self.gaussians_dir, scene)
            tokens = decoded_codes(path, chosen.ids, self.decode, device)
        if tokens.shape[1] != self.dim:
            raise InputError(chosen.path, f"tokens have D = {tokens.shape[1]}, not {self.dim}")
        return split_blocks(tokens.to(device))
