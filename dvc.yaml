stages:
  synth:
    cmd: splattalk synth --scenes-out data/scenes --qa-out data/qa --splits-out data/splits
    deps:
      - pipeline/stages/synth.py
      - pipeline/core
      - pipeline/synth
    params:
      - synth
    outs:
      - data/scenes
      - data/qa
      - data/splits

  sample-frames:
    cmd: splattalk sample-frames --scenes-root ${scenes_root} --out data/views
    deps:
      - ${scenes_root}
      - pipeline/stages/sample_frames.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
    params:
      - sample_frames
    outs:
      - data/views

  make-tiny-vlm:
    cmd: splattalk make-tiny-vlm --corpus data/qa --out data/models/tiny-llava-ov
    deps:
      - data/qa
      - pipeline/stages/make_tiny_vlm.py
      - pipeline/core
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/configs.py
      - pipeline/vlm/model.py
      - pipeline/vlm/tiny.py
    params:
      - make_tiny_vlm
    outs:
      - data/models/tiny-llava-ov

  extract-tokens:
    cmd: splattalk extract-tokens --views data/views --out data/tokens --model ${extract_tokens.model}
    deps:
      - data/views
      - ${extract_tokens.model}
      - pipeline/stages/extract_tokens.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/model.py
    params:
      - extract_tokens
    outs:
      - data/tokens

  train-ae:
    cmd: >-
      splattalk train-ae --tokens data/tokens --split data/splits/scannetv2_train.txt
      --out data/ae --live reports/train_ae
    deps:
      - data/tokens
      - data/splits/scannetv2_train.txt
      - pipeline/stages/train_ae.py
      - pipeline/artifacts/scannet.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
    params:
      - train_ae
    outs:
      - data/ae/model.safetensors
      - data/ae/config.json
    metrics:
      - data/ae/metrics.json:
          cache: false
      - reports/train_ae/metrics.json:
          cache: false
    plots:
      - reports/train_ae/plots/metrics:
          x: step
          cache: false

  encode-targets:
    cmd: splattalk encode-targets --tokens data/tokens --ae data/ae --out data/targets --prune
    deps:
      - data/tokens
      - data/ae/model.safetensors
      - data/ae/config.json
      - pipeline/stages/encode_targets.py
      - pipeline/artifacts/tokens.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/autoencoder
      - pipeline/core
    params:
      - encode_targets
    outs:
      - data/targets:
          persist: true

  train-splat:
    cmd: >-
      splattalk train-splat --views data/views --targets data/targets --out data/splat
      --checkpoints data/splat_checkpoints --metrics reports/train_splat/metrics.json
      --live reports/train_splat/live
    deps:
      - data/views
      - data/targets
      - pipeline/stages/train_splat.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
      - pipeline/freesplat
      - splatcore
    params:
      - train_splat
    outs:
      - data/splat
    metrics:
      - reports/train_splat/metrics.json:
          cache: false
    plots:
      - reports/train_splat/live/plots/metrics:
          x: step
          cache: false
          persist: true

  export-gaussians:
    cmd: >-
      splattalk export-gaussians --views data/views --splat data/splat --out data/gaussians
      --previews reports/previews --prune
    deps:
      - data/views
      - data/splat
      - pipeline/stages/export_gaussians.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/scene_files.py
      - pipeline/artifacts/tables.py
      - pipeline/artifacts/views.py
      - pipeline/artifacts/zarr_groups.py
      - pipeline/core
      - pipeline/freesplat
      - splatcore
    params:
      - export_gaussians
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
      splattalk finetune --qa data/qa --selected data/selected --gaussians data/gaussians
      --ae data/ae --tokens data/tokens --out data/lora
    deps:
      - data/qa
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
      - data/lora

  answer:
    cmd: >-
      splattalk answer --qa data/qa --selected data/selected --gaussians data/gaussians
      --ae data/ae --tokens data/tokens --lora data/lora --out data/answers
    deps:
      - data/qa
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
    outs:
      - data/answers:
          persist: true

  evaluate:
    cmd: >-
      splattalk evaluate --qa data/qa --answers data/answers --selected data/selected
      --metrics reports/metrics --tables reports/tables.md
    deps:
      - data/qa
      - data/answers
      - data/selected
      - ${score.judge}
      - pipeline/stages/evaluate.py
      - pipeline/artifacts/gaussians.py
      - pipeline/artifacts/qa.py
      - pipeline/artifacts/tables.py
      - pipeline/core
      - pipeline/metrics
      - pipeline/vlm/checkpoints.py
      - pipeline/vlm/model.py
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
    outs:
      - reports/tables.md:
          cache: false
