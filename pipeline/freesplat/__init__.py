"""FreeSplat with a language head: posed RGB views -> 3D Gaussians with colour and codes."""
