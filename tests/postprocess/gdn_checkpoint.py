"""A tiny GDN checkpoint in the layout ``stereo-lightning fit`` writes for a ``GDNTask``, for the pipeline tests."""

from __future__ import annotations

from pathlib import Path

import torch

from stereo_lightning.models.gdn import GlobalDisparityNetwork

GDN_CLASS_PATH = "stereo_lightning.models.gdn.GlobalDisparityNetwork"


def save_gdn_checkpoint(path: Path, num_disp: int, seed: int = 0, *, record_network: bool = True) -> Path:
    """Write a checkpoint whose ``network.*`` weights are a random ``GlobalDisparityNetwork(num_disp)``.

    Args:
        path: the ``.ckpt`` file to write.
        num_disp: ``D`` of the network.
        seed: seed of its random weights.
        record_network: record the architecture in ``hyper_parameters["network"]`` as the CLI does (``False``: a
            task built from Python, whose checkpoint holds the weights only).
    """
    torch.manual_seed(seed)
    network = GlobalDisparityNetwork(num_disp)
    state = {f"network.{k}": v for k, v in network.state_dict().items()}
    hparams: dict[str, object] = {}
    if record_network:
        hparams["network"] = {"class_path": GDN_CLASS_PATH, "init_args": {"num_disp": num_disp}}
    torch.save({"state_dict": state, "hyper_parameters": hparams, "pytorch-lightning_version": "2.6.0"}, path)
    return path
