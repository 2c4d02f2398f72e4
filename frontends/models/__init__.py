"""Shipped model weights (mono-ssl checkpoints), loaded by the ``neural`` front-end by name (``model:``).

* ``shipped`` -- ``filter_attention.pt``: the project's model, trained on Sim4 (``filter_attention.json``);
* ``paper-room`` -- ``paper_room.pt``: the paper authors' released weights (simulation, then fine-tuned on
  recordings in the paper's 5.9 x 6.9 x 2.9 m room), converted to this format with a sigma calibration of
  the project's (``paper_room.json``); MIT licence, © 2025 JiangWAV: see ``paper_room.LICENSE``;
* ``distilled`` -- ``distilled.pt``: the paper's network trained toward the mean of the two models above
  (``configs/train/distilled.yaml``, ``distilled.json``), so derived from the paper-room weights' outputs too:
  see ``distilled.LICENSE``;
* ``distilled-wide`` -- ``distilled_wide.pt``: the distilled model distilled further toward the same mean on
  the directional data set's rooms, offices to halls (``configs/train/distilled_wide.yaml``,
  ``distilled_wide.json``); see ``distilled_wide.LICENSE``;
* ``distilled-omni`` -- ``distilled_omni.pt``: distilled-wide distilled further with the teachers hearing each
  segment from an omnidirectional loudspeaker and the student from the data set's directional one
  (``configs/train/distilled_omni.yaml``, ``distilled_omni.json``); see ``distilled_omni.LICENSE``.
"""

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent
#: Model name -> checkpoint file in this folder.
NAMED_MODELS = {"shipped": "filter_attention.pt", "paper-room": "paper_room.pt", "distilled": "distilled.pt",
                "distilled-wide": "distilled_wide.pt", "distilled-omni": "distilled_omni.pt"}


def model_path(name: str) -> Path:
    """The checkpoint file of the named model ``name`` (a key of :data:`NAMED_MODELS`)."""
    return MODELS_DIR / NAMED_MODELS[name]
