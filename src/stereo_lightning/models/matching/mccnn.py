"""MC-CNN matching-cost networks (Žbontar & LeCun, JMLR 2016), with the authors' published hyper-parameters.

* :class:`MCCNNFast`: ``num_layers`` 3×3 convolutions with ReLU between them (none after the last), L2
  normalisation, cost ``-<û_L, û_R>``. KITTI: 4 layers × 64 maps (9×9 patches); Middlebury: 5 layers.
* :class:`MCCNNAccurate`: ReLU after every convolution including the last, then
  ``concat(u_L, u_R) → fc_layers × [FC + ReLU] → FC 1``; cost ``sigmoid(logit)``. KITTI: 4 conv × 112 maps,
  4 FC × 384; Middlebury: 5 conv, 3 FC.

Weights and biases use the Torch-7 default ``U(±1/sqrt(fan_in))``.
"""

from __future__ import annotations

from torch import Tensor, nn

from stereo_lightning.checks import check_positive_int
from stereo_lightning.models.layers import DecisionMLP, conv2d, torch7_init_
from stereo_lightning.models.matching.base import MatchingNetwork, NetworkKind

__all__ = ["MCCNNAccurate", "MCCNNFast"]


class _MCCNN(MatchingNetwork):
    """Plain stack of 3×3 convolutions (padded only at test time)."""

    convs: nn.ModuleList
    relu_last: bool

    def __init__(self, in_channels: int, num_layers: int, num_features: int, kind: NetworkKind,
                 relu_last: bool) -> None:
        """The tower of ``num_layers`` convolutions (``relu_last``: a ReLU after the last one too)."""
        super().__init__(in_channels, 2 * num_layers + 1, num_features, kind)
        self.num_layers = check_positive_int(num_layers, "num_layers", type(self).__name__, minimum=1)
        self.convs = nn.ModuleList(
            nn.Conv2d(in_channels if i == 0 else num_features, num_features, 3) for i in range(num_layers)
        )
        self.relu_last = relu_last

    def _describe(self, x: Tensor, same_padding: bool) -> Tensor:
        pad = 1 if same_padding else 0
        last = len(self.convs) - 1
        for i, conv in enumerate(self.convs):
            assert isinstance(conv, nn.Conv2d)
            x = conv2d(conv, x, padding=pad, channels_last=same_padding, relu=i < last or self.relu_last)
        return x


class MCCNNFast(_MCCNN):
    """MC-CNN-fast: siamese convolutions, L2-normalised descriptors, cost = ``-<û_L, û_R>``.

    Example:
        >>> net = MCCNNFast()  # KITTI: 4 layers, 64 maps, 9x9 patches
        >>> net.patch_size
        9
    """

    def __init__(self, in_channels: int = 1, num_layers: int = 4, num_features: int = 64) -> None:
        """Create the network.

        Args:
            in_channels: image channels (1 = gray as in MC-CNN, 3 = RGB).
            num_layers: number of 3×3 convolutions (KITTI 4, Middlebury 5); patch size ``2 * num_layers + 1``.
            num_features: feature maps per layer (64).
        """
        super().__init__(in_channels, num_layers, num_features, "fast", relu_last=False)
        torch7_init_(self)


class MCCNNAccurate(_MCCNN):
    """MC-CNN-accurate: siamese convolutions + fully connected decision network, cost = ``sigmoid(logit)``.

    Example:
        >>> net = MCCNNAccurate(num_layers=5, fc_layers=3)  # Middlebury
        >>> net.patch_size, len(net.decision.layers)
        (11, 4)
    """

    def __init__(
        self,
        in_channels: int = 1,
        num_layers: int = 4,
        num_features: int = 112,
        fc_layers: int = 4,
        fc_units: int = 384,
    ) -> None:
        """Create the network.

        Args:
            in_channels: image channels.
            num_layers: number of 3×3 convolutions, each followed by a ReLU (KITTI 4, Middlebury 5).
            num_features: feature maps per layer (112).
            fc_layers: hidden fully connected layers of the decision network (KITTI 4, Middlebury 3).
            fc_units: units per hidden layer (384).
        """
        super().__init__(in_channels, num_layers, num_features, "accurate", relu_last=True)
        self.decision = DecisionMLP(num_features, fc_units, fc_layers)
        torch7_init_(self)
