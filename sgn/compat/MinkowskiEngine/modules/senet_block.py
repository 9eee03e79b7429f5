"""``MinkowskiEngine.modules.senet_block``: refused by name. ME 0.5.4's SE blocks cannot be built
(they pass ``D=`` to ``BasicBlock`` / ``Bottleneck``, which take ``dimension=``); an SE layer is
``MinkowskiGlobalPooling`` -> ``MinkowskiLinear``s -> ``MinkowskiSigmoid`` ->
``MinkowskiBroadcastMultiplication`` with the input."""

from sgn.compat.MinkowskiEngine.errors import refused

_WHY = "ME 0.5.4's SE blocks fail to construct; compose MinkowskiGlobalPooling, MinkowskiLinear and " \
       "MinkowskiBroadcastMultiplication"
SELayer = refused("MinkowskiEngine.modules.senet_block.SELayer", _WHY)
SEBasicBlock = refused("MinkowskiEngine.modules.senet_block.SEBasicBlock", _WHY)
SEBottleneck = refused("MinkowskiEngine.modules.senet_block.SEBottleneck", _WHY)
