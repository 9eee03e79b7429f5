# SGN-L on SSCBench-KITTI-360 (SPEC §10): ResNet-18, C = 64, MSSP depth 1, 5 frames.
name: sgn_l_kitti360
data:
  dataset: kitti360
  root: data/kitti360
  frames: [0, -12, -9, -6, -3]
  grid_size: [256, 256, 32]
  voxel_size: 0.2
  origin: [0.0, -25.6, -2.0]
  image_size: [376, 1408]
  num_classes: 19
  depth_dir: msnet3d_depth
  lidar_dir: msnet3d_pseudo_lidar
model:
  embed_dims: 64
  backbone:
    depth: 18
    width: 64
    out_indices: [3]       # layer3, stride 16, 256 channels
    frozen_stages: 1       # stem + layer1 frozen; all backbone BN frozen
    pretrained: null       # local path to torchvision resnet18-5c106cde.pth
  mssp_depth: 1
  geo_head_depth: 1
  svpn: {point_channels: 16, sfe_blocks: 2, guidance_channels: 8, scales: [2, 4, 6, 8]}
  sgb_scales: [2, 4, 6, 8]
  seed_threshold: 0.0      # logit > 0  <=>  sigmoid > 0.5
  min_seeds: 2
train:
  epochs: 48
  batch_size: 1
  lr: 2.0e-4
  weight_decay: 0.01
  betas: [0.9, 0.999]
  warmup_iters: 500
  min_lr_ratio: 1.0e-3
  grad_clip: 35.0
  val_every: 1
  seed: 0
  num_workers: 4
