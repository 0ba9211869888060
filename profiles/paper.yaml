# The paper's setting end to end (SplatTalk, ICCV 2025): LLaVA-OV-7B, the user's ScanNet scenes
# and benchmark files, 100 views at 32x32, C = 256, 44 blocks of 729 tokens, the released
# model mode and answer protocol. `splattalk profile paper` makes this params.yaml;
# docs/paper_run.md ("Running the paper's setting") lists what to put where. No stage writes under the roots.

# The user's data (each must exist: synth / make-tiny-vlm stop with a line naming the param).
scenes_root: data/scannet/scans  # SensReader exports: <scene>/color, depth, pose, intrinsic
qa_root: data/benchmarks  # ScanQA_v1.0_val.json, v1_balanced_*_test_scannetv2.json, msqa_scannet_test.json
splits_root: data/scannet/splits  # ScanNet's scannetv2_train.txt, scannetv2_val.txt

scenes:
  splits: [train, val]  # ScanNet's training scans (train-ae, train-splat) and the val scans asked about
  missing: error  # skip: run on the scenes you exported, counted in the logs

synth:
  enabled: false  # checks the three roots above, writes only data/synth/disabled.json

sample_frames:
  count: 100  # the paper's 100 context views
  pool: 0  # every usable frame, as released (train-splat draws from them; docs/paper_run.md, "Frame pool")
  seed: 0
  splat_height: 32
  splat_width: 32
  resize: released  # official: bicubic to 640 x 480, LANCZOS to 43 x 32, crop; cx, cy of the full frame
  workers: 8  # processes decoding a scene's frames (no output depends on it)

make_tiny_vlm:  # demo tooling, not in the DAG: splattalk make-tiny-vlm builds a random tiny VLM
  seed: 0
  image_size: 384  # SigLIP so400m input; 384 // 14 = 27 -> the real 27x27 = 729-token grid
  patch_size: 14
  vision_hidden: 32  # paper (SigLIP so400m): 1152
  vision_layers: 2  # paper: 26 (llava-hf drops SigLIP's last layer)
  vision_heads: 2
  vision_intermediate: 64
  text_hidden: 64  # = D of the token store; paper (Qwen2-7B): 3584
  text_layers: 2
  text_heads: 4
  text_kv_heads: 2
  text_intermediate: 128
  vocab_size: 600  # BPE target on the QA corpus
  max_positions: 32768  # 44 x 729 = 32,076 visual tokens + the question

pretrain_tiny_vlm:  # demo tooling, not in the DAG; splattalk pretrain-tiny-vlm: 2D captions + questions of its own rooms
  seed: 1000  # its rooms' stream (ids pre0000_00 ...), disjoint from synth's scenes
  n_scenes: 120
  heldout_scenes: 24
  frames_per_scene: 8
  objects_min: null  # objects per room; null: the synth section's
  objects_max: null
  tower_steps: 500  # stage 0: the tower learns each patch's kind and colour (pipeline/vlm/tower.py)
  tower_batch: 16
  tower_lr: 3.0e-3
  caption_steps: 200  # stage 1: "<colour> <label>, ..." captions of the visible objects
  qa_steps: 1000  # stage 2: frame-level questions, 20% captions, 5% without the image
  batch_size: 32
  lr: 2.0e-3
  stride: 3  # training examples show one real token per 3x3 cell (81 of the 729)
  min_patches: 2.0
  caption_share: 0.2
  blind_share: 0.05
  instruction_share: 0.5  # questions followed by answer.instructions' short-answer line
  max_blocks: 4  # token positions as in prompts of 1..4 blocks (the pipeline's layout)
  max_frames: 4  # frames of one room per example, one block each: what the 2D baseline shows
  full_share: 0.0  # examples with all 729 tokens (0.03 made steps ~4x slower: batches pad to 760)
  full_steps: 0  # stage 3: questions on whole 729-token grids, batches of full_batch
  full_batch: 8
  vision_layers_trained: 0  # the vision tower stays frozen
  eval_questions: 300
  feature_batch: 16
  threads: 1

extract_tokens:
  # `hf download llava-hf/llava-onevision-qwen2-7b-ov-hf --revision <commit> --local-dir <this>`;
  # put that commit in revision (recorded in every token store).
  model: data/models/llava-onevision-qwen2-7b-ov-hf
  revision: null
  dtype: float16  # as released (fp16); auto would be bf16 on CUDA
  batch_size: 64
  # token sample: frames of the pool whose raw tokens are stored, spaced (train-ae reads
  # them, the frames sampler shows them); every pool frame gets codes (encode-targets)
  frames: 44  # >= train_ae.frames_per_scene (20) and select_tokens.n_blocks (44)
  decode_workers: 2  # threads decoding the scan's frames per process
  codec: zstd
  level: 1

train_ae:
  encoder_dims: [2048, 1024, 512, 256]  # D = 3584 -> ... -> C = 256
  decoder_dims: [512, 1024, 2048]
  lr: 1.0e-4
  weight_decay: 0.01
  loss: released  # the released train.py: MSE + 1 - mean cosine per channel down the batch
  batch_size: 256
  epochs: 100
  frames_per_scene: 20
  heldout_fraction: 0.1
  buffer_frames: 8
  eval_batch_size: 4096
  read_workers: 8
  threads: 0
  seed: 0

encode_targets:
  batch_frames: 64
  decode_workers: 2  # threads decoding the scan's frames per process

score:
  protocol: leo
  prediction_field: prediction
  judge: data/models/llava-onevision-qwen2-7b-ov-hf  # MSQA LLM-Match judge (MSR3D used GPT-4o)
  judge_revision: null
  judge_dtype: auto
  judge_max_new_tokens: 16

export_gaussians:
  preview_views: 3
  preview_scale: 4
  threads: 0
  fusion_rel_threshold: null
  fusion_abs_threshold: null
  view_order: released  # fused from a random context view, wrapping round, as released

sampler: entropy

select_tokens:
  n_blocks: 44  # 44 x 729 = 32,076 tokens
  order: score
  seed: 0
  chunk: 65536
  fps_height: 7
  neighbours: 10
  density_order: draw  # density rows in draw order, as released
  frames_pick: random  # the 2D baseline's frames: torch.randperm from `seed`, as released
  entropy_precision: released  # fp16 as released: NaN-entropy rows ranked first

answer:
  model: data/models/llava-onevision-qwen2-7b-ov-hf
  revision: null
  dtype: float16  # as released (fp16)
  datasets: [scanqa, sqa3d, msqa]
  split: val  # ScanQA is scored on val; SQA3D and MSQA on their test files (named below)
  files:
    scanqa: ["ScanQA_v1.0_{split}.json"]
    sqa3d: ["v1_balanced_questions_test_scannetv2.json",
            "v1_balanced_sqa_annotations_test_scannetv2.json"]
    msqa: ["msqa_scannet_test.json"]
  instructions: {}  # the released answer protocol: no instruction,
  max_new_tokens: 1024  # up to 1,024 new tokens,
  postprocess: released  # and commas removed from the answer
  batch_size: 8
  use_cache: true
  blind: false  # the no-visual-tokens row of the demo tables (demo: true)
  blind_prompt: newline  # the blind prompt is "\n" + the question, as released

lora:  # SplatTalk zero-shot; `-S lora.enabled=true` gives -ScanQA-FT (split train)
  enabled: false
  r: 16
  alpha: 64
  dropout: 0.05
  lr: 1.0e-5
  epochs: 1
  batch_size: 1
  weight_decay: 0.0
  warmup_ratio: 0.03
  schedule: cosine
  max_grad_norm: 1.0
  split: train
  seed: 0

train_splat:
  scene_list: data/benchmarks/ScanQA_v1.0_train.json  # the scenes of ScanQA's training questions (docs/freesplat.md: the authors' list is not published)
  code_targets: full  # the whole 27 x 27 code grid stretched over the crop, as released
  steps: 44700  # where training stops: the released checkpoint is step 44,700 (epoch=75-step=44700)
  schedule_steps: 300001  # the released config's max_steps: the one-cycle length (lr ~0.95e-4 at 44,700)
  context_views: 100
  target_views: 100
  lr: 1.0e-4
  pct_start: 0.001
  grad_clip: 0.01
  lpips_net: vgg  # needs the VGG weights in TORCH_HOME
  view_sampler: released  # per-step draw from the whole frame pool
  cycle_momentum: false  # the released one-cycle schedule
  loss:
    rgb: 1.0
    lpips: 0.05
    code_mse: 1.0
    code_cosine: 1.0
    depth: 0.0  # paper: 0 (RGB only); > 0: |log depth - log sensor depth|, context + target views
  model:
    mode: released  # the released architecture and forward
    backbone: tf_efficientnetv2_s.in21k_ft_in1k
    pretrained: true
    latent_dim: 64
    num_views: 16
    num_planes: 128
    depth_candidates: 128
    cv_channels: [64, 128, 256, 384]
    decoder_channels: [256, 128, 64, 64]
    near: 0.5
    far: 15.0
    color_from_pixels: false
  checkpoint_every: 100
  keep_checkpoints: 3
  eval_targets: 4
  threads: 0
  seed: 0

released:  # the authors' trained models in place of training (docs/paper_run.md, "Using the released checkpoints")
  splattalk_ckpt: released/none  # the 3D model's Lightning .ckpt; released/none = train from scratch
  autoencoder_pth: released/none  # best_ckpt.pth; released/none = train-ae trains from scratch

import_checkpoint:  # import-checkpoint and train-splat with released.splattalk_ckpt: what the .ckpt lacks
  num_views: 16
  depth_multiplier: 1.0

ablate:
  samplers: [entropy, fps, random, density, frames]
  blocks: [1, 44]
  jobs: 1

distributed:  # one process per GPU of an 8-GPU node (docs/paper_run.md, "Every GPU of a node")
  launcher: torchrun --standalone --nproc-per-node 8 --no-python  # "" = one process
  timeout_s: 7200  # a rank waits this long at a barrier for the others (answer's uneven loads)
