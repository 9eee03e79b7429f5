"""``MinkowskiEngine.modules``: the residual blocks ME's ResNet / MinkUNet examples import."""

from sgn.compat.MinkowskiEngine.modules import resnet_block, senet_block
from sgn.compat.MinkowskiEngine.modules.resnet_block import BasicBlock, Bottleneck

__all__ = ["resnet_block", "senet_block", "BasicBlock", "Bottleneck"]
