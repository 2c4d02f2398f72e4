"""Write the ``paper-room`` model (frontends/models/paper_room.pt and .json) from the paper authors' release.

Their checkpoint is read (and converted: :mod:`frontends.authors`) by the project's loader; only the weights
are kept. Its sigma calibration is fitted as the shipped model's was (:func:`mono_ssl.training.finalize`):
maximum likelihood of ``sigma(d) = max(0.02, a + b d)`` on 840 Sim4 validation segments (5 rooms neither
model trained on), RIR mode ``mix``; then 1,000 test segments each of Sim1..Sim4 are measured with it.

    python benchmarks/ship_paper_room.py [--src ../shared/seed_model/single-mic-ssl_real_finetune_epoch300.tar]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from frontends.models import MODELS_DIR, model_path
from mono_ssl.training import ship_external_model

#: The shipped model's calibration data (its train_config's data keys; frontends/models/filter_attention.json).
CALIBRATION = {"dataset": "sim4", "val_samples": 840, "calibrate_t60": "mix", "segment_seconds": 0.2,
               "sigma_min": 0.02, "test_samples": 1000, "test_datasets": ["sim1", "sim2", "sim3", "sim4"],
               "eval_batch_size": 168, "seed": 0}
SOURCE = ("The paper authors' released checkpoint single-mic-ssl_real_finetune_epoch300.tar (repository "
          "JiangWAV/single-mic-SSL, output/real_finetune/.../model_epoch_0300_loss_0.1096.tar; epoch 315): trained "
          "on their 100-room simulation, then fine-tuned for 300 epochs on recordings in the paper's real room "
          "(5.9 x 6.9 x 2.9 m). Weights only; their optimiser state is not shipped.")
NOTES = ("Runs with the authors' input front (x / (max|x| + 1e-8), 192 more samples of reflect padding: 29 frames "
         "per 0.2 s) and their attention normalisation (over channels at every bin). Sigma calibrated here on "
         "Sim4 validation segments, as the shipped model's; the test figures are simulated rooms, not the paper's "
         "real room it was fine-tuned in.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--src", default="../shared/seed_model/single-mic-ssl_real_finetune_epoch300.tar")
    parser.add_argument("--licence", default=None, help="their LICENSE file (default: next to --src)")
    args = parser.parse_args()
    src = Path(args.src)
    licence = Path(args.licence) if args.licence else src.with_name("LICENSE")
    notice = licence.read_text()
    dst = model_path("paper-room")
    pt, js = ship_external_model(src, dst, CALIBRATION, source=SOURCE, licence=notice, notes=NOTES)
    (MODELS_DIR / "paper_room.LICENSE").write_bytes(licence.read_bytes())  # their file as it is
    print(f"wrote {pt}, {js} and {MODELS_DIR / 'paper_room.LICENSE'}")


if __name__ == "__main__":
    main()
