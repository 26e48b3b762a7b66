"""The bundled gSDF model (Chen et al., CVPR 2023) in PyTorch: the optional extra ``[model]``.

Submodules (docs/gsdf.md): ``config`` (no torch), ``kinematics``, ``features``, ``networks``,
``model``, ``losses``, ``samples`` (no torch), ``data``, ``train``, ``reconstruct``,
``release`` (the release's checkpoints). This
package file imports nothing, so that ``hogsdf.config`` works without torch; the
others need it::

    from hogsdf.config import get_config
    from hogsdf.train import train
    from hogsdf.reconstruct import predict
"""

__all__ = ["setup_torch", "INSTALL_HINT", "config", "data", "features", "kinematics", "losses", "model", "networks",
           "reconstruct", "release", "samples", "train"]

#: How to install torch and the extra (the README's command).
INSTALL_HINT = 'pip install torch==2.13.0 && pip install -e ".[model]"'



def setup_torch(device: str = "cpu", threads: int | None = None) -> None:
    """Import torch (clear error when the extra is missing), check ``device``, set CPU threads."""
    from hoprep.errors import HoprepError, InputError

    try:
        import torch
    except ImportError as exc:
        raise HoprepError(f"hogsdf needs PyTorch: {INSTALL_HINT}") from exc
    if device == "cuda" and not torch.cuda.is_available():
        raise HoprepError("--device cuda given but torch sees no CUDA device")
    if device not in ("cpu", "cuda"):
        raise InputError(None, f"device must be 'cpu' or 'cuda', got {device!r}")
    if threads:
        torch.set_num_threads(int(threads))
