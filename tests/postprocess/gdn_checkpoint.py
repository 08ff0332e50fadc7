"""A tiny ``GDNTask`` checkpoint, as ``stereo-lightning fit`` writes it, for the pipeline tests."""

from __future__ import annotations

from pathlib import Path

import torch
from lightning.pytorch import Trainer

from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.tasks.gdn import GDNTask

GDN_CLASS_PATH = "stereo_lightning.models.gdn.GlobalDisparityNetwork"


def save_gdn_checkpoint(path: Path, num_disp: int, seed: int = 0, *, record_network: bool = True) -> Path:
    """Write the Lightning checkpoint of a ``GDNTask`` around a random ``GlobalDisparityNetwork(num_disp)``.

    Args:
        path: the ``.ckpt`` file to write.
        num_disp: ``D`` of the network.
        seed: seed of its random weights (the network is the first thing built after seeding).
        record_network: record the network's ``class_path`` configuration in the hyper-parameters, as the CLI does
            for an injected network (``False``: a task built from Python, whose checkpoint holds its weights only).
    """
    torch.manual_seed(seed)
    task = GDNTask(network=GlobalDisparityNetwork(num_disp))
    if record_network:
        # What LightningCLI records: the configuration, and its instantiator for ``load_from_checkpoint``.
        task.hparams["network"] = {"class_path": GDN_CLASS_PATH, "init_args": {"num_disp": num_disp}}
        task.hparams["_class_path"] = "stereo_lightning.tasks.GDNTask"
        task.hparams["_instantiator"] = "lightning.pytorch.cli.instantiate_module"
    trainer = Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                      enable_model_summary=False, default_root_dir=str(Path(path).parent))
    trainer.strategy.connect(task)
    trainer.save_checkpoint(path)
    return Path(path)
