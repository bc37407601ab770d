"""Per-iteration traffic log of the controller: ``traffic.csv`` and SB3-logger scalars (``dist/*``, ``comm/*``)."""

from __future__ import annotations

import csv
import os
from typing import TextIO

from stable_baselines3.common.logger import Logger, configure

from sb3_lapg.torchrun.controller import IterationResult
from sb3_lapg.torchrun.transport import Traffic

TRAFFIC_CSV = "traffic.csv"
FIELDS = ("iteration", "timesteps", "mean_return", "uploads", "upload_mask", "missed_mask", "bytes_down",
          "messages_down", "bytes_up", "messages_up", "link_delay_s", "wall_s", "cumulative_uploads",
          "cumulative_bytes_down", "cumulative_bytes_up", "checkpoint_bytes_down", "checkpoint_bytes_up")
#: columns a row of an older run may lack (read as 0 on resume)
_LATER_FIELDS = ("checkpoint_bytes_down", "checkpoint_bytes_up")


def mask_text(mask: object) -> str:
    """``[True, False]`` → ``"10"`` (learner m is character m)."""
    return "".join("1" if bool(x) else "0" for x in mask)  # type: ignore[union-attr]


def read_rows(path: str) -> list[dict[str, str]]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


class RunLog:
    """One CSV row and one logger dump per iteration, appended as the run goes (flushed each row).

    A resumed run keeps the rows up to the checkpoint's iteration and drops the ones after it (iterations that
    the crash undid, which the resumed run redoes), so the CSV ends with exactly one row per iteration.

    :param logdir: the run directory.
    :param start_iteration: iterations already done (from the checkpoint; 0 for a fresh run).
    :param logger_formats: SB3 logger formats (``"csv"``, ``"tensorboard"``, ``"stdout"``).
    """

    def __init__(self, logdir: str, start_iteration: int, logger_formats: list[str]) -> None:
        os.makedirs(logdir, exist_ok=True)
        self.path = os.path.join(logdir, TRAFFIC_CSV)
        kept = []
        if start_iteration > 0 and os.path.exists(self.path):
            # a row cut short by the crash has empty fields: it is after the checkpoint anyway
            rows = [{**dict.fromkeys(_LATER_FIELDS, "0"), **{k: v for k, v in row.items() if v is not None}}
                    for row in read_rows(self.path)]
            complete = [row for row in rows if all(row.get(f) not in (None, "") for f in FIELDS)]
            kept = [row for row in complete if int(row["iteration"]) <= start_iteration]
        last = kept[-1] if kept else None
        self.cumulative_uploads = int(last["cumulative_uploads"]) if last else 0
        self.cumulative_down = int(last["cumulative_bytes_down"]) if last else 0
        self.cumulative_up = int(last["cumulative_bytes_up"]) if last else 0
        self._file: TextIO = open(self.path, "w", newline="")  # kept open for the run
        self._writer = csv.DictWriter(self._file, fieldnames=FIELDS)
        self._writer.writeheader()
        self._writer.writerows(kept)
        self._file.flush()
        folder = os.path.join(logdir, "sb3" if start_iteration == 0 else f"sb3_resumed_at_{start_iteration}")
        self.logger: Logger = configure(folder, logger_formats)

    def write(self, result: IterationResult, timesteps: int, traffic: Traffic, wall_s: float) -> None:
        uploads = int(result.uploaded.sum())
        self.cumulative_uploads += uploads
        self.cumulative_down += traffic.bytes_down
        self.cumulative_up += traffic.bytes_up
        self._writer.writerow({
            "iteration": result.iteration, "timesteps": timesteps, "mean_return": result.mean_return,
            "uploads": uploads, "upload_mask": mask_text(result.uploaded), "missed_mask": mask_text(result.missed),
            "bytes_down": traffic.bytes_down, "messages_down": traffic.messages_down, "bytes_up": traffic.bytes_up,
            "messages_up": traffic.messages_up, "link_delay_s": f"{traffic.link_delay_s:.6f}",
            "wall_s": f"{wall_s:.6f}", "cumulative_uploads": self.cumulative_uploads,
            "cumulative_bytes_down": self.cumulative_down, "cumulative_bytes_up": self.cumulative_up,
            # learners' local states for a checkpoint or a resume: not gradient traffic, so not in bytes_*
            "checkpoint_bytes_down": traffic.checkpoint_bytes_down, "checkpoint_bytes_up": traffic.checkpoint_bytes_up,
        })
        self._file.flush()
        log = self.logger
        log.record("dist/bytes_up", traffic.bytes_up)
        log.record("dist/bytes_down", traffic.bytes_down)
        log.record("dist/messages_up", traffic.messages_up)
        log.record("dist/messages_down", traffic.messages_down)
        log.record("dist/total_bytes_up", self.cumulative_up)
        log.record("dist/total_bytes_down", self.cumulative_down)
        log.record("dist/link_delay_s", traffic.link_delay_s)
        log.record("dist/checkpoint_bytes_up", traffic.checkpoint_bytes_up)
        log.record("dist/checkpoint_bytes_down", traffic.checkpoint_bytes_down)
        log.record("dist/iteration_time_s", wall_s)
        log.record("dist/missed_learners", int(result.missed.sum()))
        log.record("time/iterations", result.iteration)
        log.dump(step=timesteps)

    def close(self) -> None:
        self._file.close()
        self.logger.close()
