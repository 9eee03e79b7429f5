# SGN-tiny on NYUv2 at CPU size, for the tests, `sgn demo --dataset nyuv2` and synthetic rooms:
# the SGN-S NYU architecture with a quarter-width, quarter-depth EfficientNet, C = 16 and MSSP
# depth 1, on the same 60x60x36 grid; the image (and the depth map back-projected to the pseudo points) is resized to 120x160.
name: sgn_tiny_nyuv2
data:
  dataset: nyuv2
  root: data/synthetic_nyu
  frames: [0]
  grid_size: [60, 60, 36]
  voxel_size: 0.08
  origin: [0.0, 0.0, 0.0]
  image_size: [120, 160]
  num_classes: 12
  depth_dir: null                 # the Kinect depth PNGs
  eval_ranges: []
model:
  embed_dims: 16
  backbone:
    arch: efficientnet
    width_mult: 0.25
    depth_mult: 0.25
    out_indices: [3, 4, 5]
    frozen_stages: 0
    pretrained: null
  mssp_depth: 1
  geo_head_depth: 1
  svpn: {point_channels: 16, sfe_blocks: 2, guidance_channels: 8, scales: [2, 4, 6, 8]}
  sgb_scales: [2, 4, 6, 8]
  seed_threshold: 0.0
  min_seeds: 2
train:
  epochs: 4
  batch_size: 2
  lr: 1.0e-3
  weight_decay: 1.0e-3
  betas: [0.9, 0.999]
  warmup_iters: 10
  min_lr_ratio: 1.0e-3
  grad_clip: 35.0
  val_every: 1
  val_split: test
  seed: 0
  num_workers: 0
