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
