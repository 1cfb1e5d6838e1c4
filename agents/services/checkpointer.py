"""Where an agent keeps its learned profiles between trials, and resumes them from."""

from __future__ import annotations

import logging
from pathlib import Path

from dilic.protocol.messages import AgentConfig

from ..core.law import Profiles
from ..results.storage import Checkpoint, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)


def resumable(saved: Checkpoint, c: AgentConfig) -> bool:
    """A checkpoint this agent may go on from: of this run, with profiles of its trial length."""
    return saved.run == c.run and saved.profiles.alpha.shape == (c.samples,) \
        and (saved.profiles.pose is not None) == c.input_path


class Checkpointer:
    """Where an agent keeps its learned profiles after each trial, written atomically
    (``path`` None: nowhere), and from where it resumes them when it starts again."""

    def __init__(self, path: Path | None, agent: int) -> None:
        self.path, self.agent = path, agent

    def resume(self, c: AgentConfig) -> Checkpoint | None:
        """The checkpoint this agent goes on from: of this run, with profiles of its trial length."""
        saved = load_checkpoint(self.path) if self.path is not None else None
        if saved is None:
            return None
        if not resumable(saved, c):
            log.info("agent %d: %s is of another run; starting with fresh profiles", self.agent, self.path)
            return None
        log.info("agent %d: resumed its profiles after trial %d from %s", self.agent, saved.iteration, self.path)
        return saved

    def save(self, run: str, iteration: int, profiles: Profiles, before: Profiles | None) -> None:
        if self.path is not None:
            save_checkpoint(self.path, Checkpoint(iteration=iteration, run=run, profiles=profiles, before=before))
