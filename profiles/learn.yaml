# The learning profile (benchmarks/learning.py, docs/learning.md): the demo with 24 training
# and 40 held-out rooms of 2-4 objects, 40 questions per room, 4 blocks, the pretrained tiny VLM
# (`splattalk pretrain-tiny-vlm --params profiles/learn.yaml --out models/tiny-llava-ov-2d`).

# What the run reads: the demo's synth writes these; a real profile names the user's folders.
scenes_root: data/synth/scenes  # a folder of scene folders in the ScanNet export layout
qa_root: data/synth/qa  # the benchmark files, named as the benchmarks ship them
splits_root: data/synth/splits  # ScanNet's split files scannetv2_<split>.txt

scenes:  # which scene folders of scenes_root the run processes
  splits: [train, val]  # those listed in <splits_root>/scannetv2_<split>.txt; [] = every folder
  missing: error  # a listed scene absent from scenes_root: error (naming it) | skip (counted)

synth:  # procedural rooms for the demo and CI, written to data/synth/{scenes,qa,splits}
  enabled: true  # false (real profiles): checks the three roots, writes only disabled.json
  seed: 0
  n_train_scenes: 24  # learn profile
  n_val_scenes: 40  # learn profile
  frames_per_scene: 40
  color_width: 320  # colour and depth at different resolutions, as in ScanNet
  color_height: 240
  depth_width: 160
  depth_height: 120
  fov_deg: 65.0  # horizontal field of view of both cameras
  room_size_min: 4.0  # floor sides, metres
  room_size_max: 7.0
  room_height_min: 2.6
  room_height_max: 3.0
  objects_min: 2  # learn profile: 2-4 objects a room, where the tiny VLM reads colour from
  objects_max: 4  # four frames (docs/learning.md, "A world the 2D baseline can read")
  stack_probability: 0.6  # chance a small object is put on a free table/desk/cabinet
  camera_height_min: 1.5  # at least 1.5: the tallest stack is 1.45 m
  camera_height_max: 1.9
  questions_per_scene: 40  # learn profile
  situations_per_scene: 2  # agent positions for SQA3D / MSQA
  jpeg_quality: 95

sample_frames:
  count: 16  # context views (export-gaussians' model input); paper: 100
  pool: 0  # frames kept, uniform: 0 = every usable frame (train-splat draws from them)
  seed: 0
  splat_height: 32  # paper: 32 x 32
  splat_width: 32
  resize: ours  # splat images: one LANCZOS resize, cx shifted by the crop (paper: released)
  workers: 1  # processes decoding a scene's frames (no output depends on it)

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

pretrain_tiny_vlm:  # splattalk pretrain-tiny-vlm: 2D captions + questions of its own rooms
  seed: 1000  # its rooms' stream (ids pre0000_00 ...), disjoint from synth's scenes
  n_scenes: 120
  heldout_scenes: 24
  frames_per_scene: 8
  objects_min: 4  # its rooms keep the clutter the shipped model was trained on
  objects_max: 10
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
  full_steps: 200  # stage 3: questions on whole 729-token grids, batches of full_batch
  full_batch: 8
  vision_layers_trained: 0  # the vision tower stays frozen
  eval_questions: 300
  feature_batch: 16
  threads: 1

extract_tokens:
  model: models/tiny-llava-ov-2d  # learn profile: the shipped trained tiny VLM
  revision: null  # pin a commit sha when model is a hub id
  dtype: auto  # bf16 on CUDA, float32 on CPU
  batch_size: 16  # paper: 64
  # token sample: frames of the pool whose raw tokens are stored, spaced (train-ae reads
  # them, the frames sampler shows them); every pool frame gets codes (encode-targets)
  frames: 0  # 0 = every pool frame (as released)
  decode_workers: 2  # threads decoding the scan's frames per process
  codec: zstd  # none | zstd | blosc-zstd | blosc-lz4 (docs/tokens.md)
  level: 1  # 0..22 with zstd (0 = zstd's default, 3); 0..9 with blosc-*

train_ae:  # one autoencoder over the training scenes: D -> C on the unit sphere -> D
  encoder_dims: [128, 64, 32]  # paper: [2048, 1024, 512, 256] (D -> 2048 ... -> C = 256)
  decoder_dims: [64, 128]  # paper: [512, 1024, 2048] (C -> 512 ... -> D)
  lr: 1.0e-3  # paper: 1e-4 (AdamW)
  weight_decay: 0.01  # paper: torch's AdamW default, 0.01
  loss: ours  # cosine per token; paper: released (per channel down the batch, docs/autoencoder.md)
  batch_size: 256  # paper: 256 (per rank under torchrun)
  epochs: 15  # learn profile (24 rooms; paper: 100)
  frames_per_scene: 20  # paper: 20 random frames per scene (0 = all)
  heldout_fraction: 0.1  # paper: 90/10 scene split (here seeded, at least one scene)
  buffer_frames: 8  # frames whose tokens are shuffled together
  eval_batch_size: 4096
  read_workers: 2  # zarr reader threads (8 or so on a GPU node)
  threads: 1  # torch intra-op threads (0 = torch default); paper widths: 0
  seed: 0

encode_targets:
  batch_frames: 16  # frames per forward pass
  decode_workers: 2  # threads decoding the scan's frames per process

score:  # splattalk score and the evaluate stage (docs/scoring.md)
  protocol: leo  # leo | chatscene | scanqa (ScanQA / SQA3D; MSQA always uses LLM-Match)
  prediction_field: prediction
  judge: models/tiny-llava-ov-2d  # learn profile: the shipped trained tiny VLM
  judge_revision: null  # pin a commit sha when judge is a hub id
  judge_dtype: auto
  judge_max_new_tokens: 16

export_gaussians:  # the model takes the views store's context views (paper: 100)
  preview_views: 3  # rows of reports/previews/<scene>.png, uniform over the frames
  preview_scale: 4  # each 32x32 panel upscaled to 128x128 (nearest neighbour)
  threads: 1  # torch intra-op threads (0 = torch default); paper/GPU: 0
  fusion_rel_threshold: 0.3  # PTF at export fuses when |z - depth| < max(rel x depth, abs);
  fusion_abs_threshold: 0.1  # null = the model's own (0.05, 0.1 m as released; docs/learning.md)
  view_order: ascending  # context views fused in ascending order; paper: released (from a random one)

sampler: entropy  # entropy (paper) | fps | random | density | frames; `dvc exp run -S sampler=fps`

select_tokens:
  n_blocks: 4  # learn profile
  order: score  # score (descending, as the paper) | spatial
  seed: 0
  chunk: 8192  # Gaussians decoded per forward pass (entropy)
  entropy_precision: fp32  # fp32 (exact) | released (fp16 as released: NaN rows ranked first)
  fps_height: 7  # fpsample bucket FPS KD-tree height
  neighbours: 10  # density: mean distance to this many nearest centres
  density_order: score  # density rows by descending density | draw: in draw order (as released)
  frames_pick: spaced  # 2D baseline: frames evenly spaced | random: torch.randperm (as released)

answer:
  model: models/tiny-llava-ov-2d  # learn profile: the shipped trained tiny VLM
  revision: null
  dtype: auto  # bf16 on CUDA, float32 on CPU
  datasets: [scanqa]  # learn profile
  split: val
  files:  # per dataset, inside qa_root, `{split}` filled in: the released names (synth's too)
    scanqa: ["ScanQA_v1.0_{split}.json"]
    sqa3d: ["v1_balanced_questions_{split}_scannetv2.json",
            "v1_balanced_sqa_annotations_{split}_scannetv2.json"]
    msqa: ["msqa_scannet_{split}.json"]
  # Our protocol (the tables'); the released protocol is instructions: {}, max_new_tokens:
  # 1024 and postprocess: released (docs/stages.md, "Answer protocols")
  instructions:  # text after the question
    scanqa: Answer the question using a single word or phrase.
    sqa3d: Answer the question using a single word or phrase.
  max_new_tokens: 16  # generation also stops at the end of turn (<|im_end|>)
  postprocess: none  # none | released (removes every comma)
  batch_size: 8  # questions per generate call
  use_cache: true  # KV cache (the released code runs without it: very slow at 32k tokens)
  blind: false  # learn profile
  blind_prompt: question  # the blind prompt is the question | newline: "\n" first (as released)

lora:  # the optional finetune stage; when disabled it writes data/lora/disabled.json only
  enabled: false
  r: 16
  alpha: 64
  dropout: 0.05
  lr: 1.0e-5
  epochs: 1
  batch_size: 1
  weight_decay: 0.0
  warmup_ratio: 0.03  # linear warm-up over this share of the steps (released train.py)
  schedule: cosine  # then cosine decay to 0 (train.py), or constant
  max_grad_norm: 1.0  # gradient clipping as HF Trainer; 0 turns it off
  split: train
  seed: 0

train_splat:  # FreeSplat + language head (docs/freesplat.md); paper values beside each
  scene_list: null  # every store of --views: benchmarks/learning.py passes the training rooms' only
  code_targets: crop  # code targets over the RGB's field of view; paper: full (as released)
  steps: 3000  # learn profile: the codes keep improving (docs/learning.md)
  schedule_steps: null  # the one-cycle length, null = steps; paper: 300001 (the released config)
  context_views: 4  # paper: 100
  target_views: 2  # paper: 100
  view_sampler: released  # from the whole pool per step (as released) | fixed: context only
  lr: 1.0e-3  # paper: 1e-4 (a few dozen steps need a faster schedule)
  pct_start: 0.05  # paper: 0.001
  cycle_momentum: false  # Adam's beta1 stays 0.9, as released (torch's OneCycleLR default: true)
  grad_clip: 1.0  # paper: 0.01
  lpips_net: alex  # paper: vgg; random backbone unless the weights are in TORCH_HOME
  loss:
    rgb: 1.0
    lpips: 0.05
    code_mse: 1.0
    code_cosine: 1.0
    depth: 1.0  # learn profile (paper: 0): |log depth - log sensor depth|, context + target views
  model:
    backbone: lcnet_050  # paper: tf_efficientnetv2_s.in21k_ft_in1k
    pretrained: false  # paper: true
    latent_dim: 32  # learn profile (demo 16; paper: 64): the codes and depth learn better
    num_views: 4  # paper: 16
    num_planes: 32  # paper: 128
    depth_candidates: 32  # paper: 128
    cv_channels: [16, 16, 32, 32]  # paper: [64, 128, 256, 384]
    decoder_channels: [32, 16, 16, 16]  # paper: [256, 128, 64, 64]
    near: 0.5
    far: 15.0
    color_from_pixels: true  # paper (released head): false; colours start grey
  checkpoint_every: 500  # learn profile
  keep_checkpoints: 2  # paper: 3
  eval_targets: 4
  threads: 1  # torch intra-op threads (0 = torch default); paper widths: 0
  seed: 0

released:  # the authors' trained models in place of training (docs/paper_run.md, "Using the released checkpoints")
  splattalk_ckpt: released/none  # the 3D model's Lightning .ckpt; released/none = train from scratch
  autoencoder_pth: released/none  # best_ckpt.pth; released/none = train-ae trains from scratch

import_checkpoint:  # import-checkpoint and train-splat with released.splattalk_ckpt: what the .ckpt lacks
  num_views: 16  # the released cost-volume window
  depth_multiplier: 1.0  # the released backbone's own block counts

ablate:  # splattalk ablate: DVC experiments for the paper's Tables 3 and 4 (reports/ablations.md)
  samplers: [entropy, fps, random, density, frames]
  blocks: [1, 44]  # paper Table 4: 729 vs 32,076 tokens; a small scene uses all it has
  jobs: 1  # experiments at once; each answer stage loads its own model copy

distributed:  # the GPU stages' launcher in dvc.yaml (docs/paper_run.md, "Every GPU of a node")
  launcher: ""  # one process; a GPU node: torchrun --standalone --nproc-per-node 8 --no-python
  timeout_s: 7200  # a rank waits this long at a barrier for the others (answer's uneven loads)
