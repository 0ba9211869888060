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
