stages:
  synth:
    cmd: splattalk synth --scenes-out data/scenes --qa-out data/qa --splits-out data/splits
    deps:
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
      - pipeline/sample_frames.py
      - pipeline/scannet.py
      - pipeline/views.py
    params:
      - sample_frames
    outs:
      - data/views

  make-tiny-vlm:
    cmd: splattalk make-tiny-vlm --corpus data/qa --out data/models/tiny-llava-ov
    deps:
      - data/qa
      - pipeline/tiny_vlm.py
      - pipeline/vlm.py
    params:
      - make_tiny_vlm
    outs:
      - data/models/tiny-llava-ov

  extract-tokens:
    cmd: splattalk extract-tokens --views data/views --out data/tokens --model ${extract_tokens.model}
    deps:
      - data/views
      - ${extract_tokens.model}
      - pipeline/extract_tokens.py
      - pipeline/vlm.py
      - pipeline/zarr_store.py
      - pipeline/views.py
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
      - pipeline/autoencoder.py
      - pipeline/token_loader.py
      - pipeline/train_ae.py
      - pipeline/zarr_store.py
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
    cmd: splattalk encode-targets --tokens data/tokens --ae data/ae --out data/targets
    deps:
      - data/tokens
      - data/ae/model.safetensors
      - data/ae/config.json
      - pipeline/autoencoder.py
      - pipeline/encode_targets.py
      - pipeline/token_loader.py
      - pipeline/zarr_store.py
    params:
      - encode_targets
    outs:
      - data/targets:
          persist: true
