# The embedded demo profile: synthetic scenes, a tiny LLaVA-OneVision, small widths.
# The paper's setting is documented beside each value ("paper:").

scenes_root: data/scenes  # a folder of scene folders in the ScanNet export layout

synth:
  seed: 0

sample_frames:
  count: 16  # paper: 100 context views
  seed: 0
  vlm_size: 384  # LLaVA-OneVision SigLIP input, 384 x 384
  splat_height: 32  # paper: 32 x 32
  splat_width: 32
