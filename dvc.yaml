# Every output is `persist`: DVC would otherwise delete a stage's outputs before its command
# runs, so a failed experiment (`dvc exp run -S sample_frames.count=abc`, refused by the
# params check) would lose them. Each stage therefore makes its outputs exactly what they
# should be itself: whole folders and files are replaced atomically, per-scene folders drop
# the scenes no longer in their inputs (`--prune`).
stages:
  synth:  # the demo's scenes, questions and splits; real profiles: disabled.json, the roots and
    # model directories checked, so a missing one stops the run before any work
    cmd: splattalk synth --out data/synth
    deps:
      - pipeline/stages/synth.py
      - pipeline/artifacts/qa.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/splits.py
      - pipeline/artifacts/user_data.py
      - pipeline/core
      - pipeline/synth
    params:
      - synth
      - scenes_root
      - qa_root
      - splits_root
      - extract_tokens.model
      - answer.model
      - score.judge
    outs:
      - data/synth:
          persist: true

  index-scans:  # which scans the run reads and a content digest of each (data/scans.json)
    cmd: >-
      splattalk index-scans --scenes-root ${scenes_root} --splits-root ${splits_root}
      --out data/scans.json
    # No stage depends on the scenes folder itself (a ScanNet copy is ~1 TB in 1,513 scans):
    # this one runs on every `dvc repro`, reuses the entries of unchanged scans (size, mtime,
    # inode) in seconds and leaves data/scans.json untouched when no content changed, so
    # the stages after it rerun only when a scan's content digest does.
    always_changed: true
    deps:
      - ${splits_root}
      - pipeline/stages/index_scans.py
      - pipeline/artifacts/scan_manifest.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/sens.py
      - pipeline/artifacts/splits.py
      - pipeline/artifacts/user_data.py
      - pipeline/core
    params:
      - scenes
    outs:
      - data/scans.json:  # rebuilt on every run: not cached, so DVC leaves the file alone
          persist: true
          cache: false

  sample-frames:
    cmd: splattalk sample-frames --scans data/scans.json --out data/views --prune
    deps:
      - data/scans.json
      - pipeline/stages/sample_frames.py
      - pipeline/artifacts/scan_manifest.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/sens.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
    params:
      - sample_frames
    outs:
      - data/views:
          persist: true

  extract-tokens:  # the token sample: extract_tokens.frames per scene (train-ae, 2D baseline)
    cmd: >-
      ${distributed.launcher}
      splattalk extract-tokens --views data/views --scans data/scans.json --out data/tokens
      --model ${extract_tokens.model} --prune
    deps:
      - data/views
      - data/scans.json
      - ${extract_tokens.model}
      - pipeline/stages/extract_tokens.py
      - pipeline/artifacts/scan_manifest.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/sens.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/vlm_frames.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
      - pipeline/selection/samplers.py
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/extraction.py
      - pipeline/vlm/model.py
    params:
      - extract_tokens
      - distributed
    outs:
      - data/tokens:
          persist: true

  train-ae:  # released.autoencoder_pth set: adopts that checkpoint, trains nothing
    cmd: >-
      ${distributed.launcher}
      splattalk train-ae --tokens data/tokens --split ${splits_root}/scannetv2_train.txt
      --out data/ae --live reports/train_ae
    deps:
      - data/tokens
      - ${splits_root}/scannetv2_train.txt
      - ${released.autoencoder_pth}  # released/none (a tracked placeholder) = train
      - pipeline/stages/train_ae.py
      - pipeline/artifacts/released.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/splits.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/user_data.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
    params:
      - train_ae
      - scenes.missing
      - released.autoencoder_pth
      - distributed
    outs:
      - data/ae/model.safetensors:
          persist: true
      - data/ae/config.json:
          persist: true
    metrics:
      - data/ae/metrics.json:
          cache: false
          persist: true
      - reports/train_ae/metrics.json:
          cache: false
          persist: true
    plots:
      - reports/train_ae/plots/metrics:
          x: step
          cache: false
          persist: true

  encode-targets:  # every pool frame -> VLM -> autoencoder encoder -> codes, in one pass
    cmd: >-
      ${distributed.launcher}
      splattalk encode-targets --views data/views --scans data/scans.json --ae data/ae
      --out data/targets --prune
    deps:
      - data/views
      - data/scans.json
      - data/ae/model.safetensors
      - data/ae/config.json
      - ${extract_tokens.model}
      - pipeline/stages/encode_targets.py
      - pipeline/artifacts/scan_manifest.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/sens.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/vlm_frames.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/extraction.py
      - pipeline/vlm/model.py
    params:
      - encode_targets
      - extract_tokens.model
      - extract_tokens.revision
      - extract_tokens.dtype
      - distributed
    outs:
      # Not in DVC's cache: the codes of every pool frame are the run's largest output
      # (0.93 TB for ScanNet at pool 0), and a cached copy would double it (DVC also copies
      # a hard-linked persist output before each rerun). Trusted through their stamps and
      # CRC32Cs instead; `dvc checkout` cannot bring them back, a rerun rebuilds them
      # (docs/paper_run.md, "Disk and DVC").
      - data/targets:
          persist: true
          cache: false

  train-splat:  # released.splattalk_ckpt set: adopts that checkpoint, trains nothing
    cmd: >-
      ${distributed.launcher}
      splattalk train-splat --views data/views --targets data/targets --out data/splat
      --checkpoints data/splat_checkpoints --metrics reports/train_splat/metrics.json
      --live reports/train_splat/live
    deps:
      - data/views
      - data/targets
      - ${train_splat.scene_list}  # the training scenes: a split file or ScanQA's train questions
      - ${released.splattalk_ckpt}  # released/none (a tracked placeholder) = train
      - pipeline/stages/train_splat.py
      - pipeline/artifacts/released.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/qa.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/scene_lists.py
      - pipeline/artifacts/splits.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/trained_scenes.py
      - pipeline/artifacts/user_data.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
      - pipeline/freesplat
      - splatcore
    params:
      - train_splat
      - released
      - import_checkpoint
      - scenes.missing
      - distributed
    outs:
      - data/splat:
          persist: true
    metrics:
      - reports/train_splat/metrics.json:
          cache: false
          persist: true
    plots:
      - reports/train_splat/live/plots/metrics:
          x: step
          cache: false
          persist: true

  export-gaussians:
    cmd: >-
      ${distributed.launcher}
      splattalk export-gaussians --views data/views --splat data/splat --out data/gaussians
      --previews reports/previews --prune
    deps:
      - data/views
      - data/splat
      - pipeline/stages/export_gaussians.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/trained_scenes.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
      - pipeline/freesplat
      - splatcore
    params:
      - export_gaussians
      - distributed
    outs:
      - data/gaussians:
          persist: true
      - reports/previews:
          persist: true

  select-tokens:
    cmd: >-
      splattalk select-tokens --gaussians data/gaussians --tokens data/tokens --ae data/ae
      --out data/selected --prune
    deps:
      - data/gaussians
      - data/tokens
      - data/ae/model.safetensors
      - data/ae/config.json
      - pipeline/stages/select_tokens.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/selected.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
      - pipeline/selection
    params:
      - sampler
      - select_tokens
    outs:
      - data/selected:  # persist: a failing run (`-S sampler=nope`) must not lose it
          persist: true

  finetune:  # lora.enabled false (the demo): writes data/lora/disabled.json and nothing else
    cmd: >-
      splattalk finetune --qa ${qa_root} --selected data/selected --gaussians data/gaussians
      --ae data/ae --tokens data/tokens --out data/lora
    deps:
      - ${qa_root}
      - data/selected
      - data/gaussians
      - data/ae/model.safetensors
      - data/ae/config.json
      - data/tokens
      - ${answer.model}
      - pipeline/stages/finetune.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/qa.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/selected.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/trained_scenes.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
      - pipeline/vlm/answerer.py
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/lora.py
      - pipeline/vlm/model.py
      - pipeline/vlm/prompting.py
    params:
      - lora
      - answer
    outs:
      - data/lora:
          persist: true

  answer:
    cmd: >-
      ${distributed.launcher}
      splattalk answer --qa ${qa_root} --selected data/selected --gaussians data/gaussians
      --ae data/ae --tokens data/tokens --lora data/lora --out data/answers
    deps:
      - ${qa_root}
      - data/selected
      - data/gaussians
      - data/ae/model.safetensors
      - data/ae/config.json
      - data/tokens
      - data/lora
      - ${answer.model}
      - pipeline/stages/answer.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/qa.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/selected.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
      - pipeline/vlm/answerer.py
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/lora.py
      - pipeline/vlm/model.py
      - pipeline/vlm/prompting.py
    params:
      - answer
      - lora.enabled
      - distributed
    outs:
      - data/answers:
          persist: true

  evaluate:
    cmd: >-
      splattalk evaluate --qa ${qa_root} --answers data/answers --selected data/selected
      --metrics reports/metrics --tables reports/tables.md --splat data/splat --lora data/lora
    deps:
      - ${qa_root}
      - data/answers
      - data/selected
      - data/splat
      - data/lora
      - ${score.judge}
      - pipeline/stages/evaluate.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/qa.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/selected.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/trained_scenes.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
      - pipeline/metrics
      - pipeline/selection/params.py
      - pipeline/selection/samplers.py
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/answerer.py
      - pipeline/vlm/lora.py
      - pipeline/vlm/model.py
      - pipeline/vlm/prompting.py
      - pipeline/vlm/text_lm.py
    params:
      - score
      - answer.model
      - answer.datasets
      - answer.split
      - answer.files
      - answer.blind
      - sampler
      - select_tokens.n_blocks
      - lora.enabled
    metrics:
      - reports/metrics:
          cache: false
          persist: true
    outs:
      - reports/tables.md:
          cache: false
          persist: true
