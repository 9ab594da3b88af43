"""Voice settings: section ``[voice]`` of the wayguide TOML, env ``WAYGUIDE_VOICE_<FIELD>``."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.voice.phrases import LANGUAGES
from services.voice.scheduler import DEFAULT_COOLDOWN_S, DEFAULT_MAX_PENDING, PRIORITIES
from services.voice.watchdog import HEARTBEAT_TIMEOUT_S, STARTUP_GRACE_S
from wayguide.errors import ConfigError

BACKENDS = ("espeak", "piper", "silent")
OUTPUTS = ("auto", "device", "wav", "null")
#: The services whose silence would be dangerous to mistake for "all clear".
DEFAULT_WATCHED = ["obstacles", "crossroad", "odometry", "capture"]


@dataclass
class VoiceConfig:
    backend: str = "espeak"  # espeak | piper | silent
    language: str = "en"  # a table in phrases.LANGUAGES
    voice: str = ""  # espeak voice ("" = the language's default, en-us) or a piper .onnx path
    rate_wpm: int = 175  # espeak-ng words per minute (its default; faster is harder to follow)
    cooldown_s: float = DEFAULT_COOLDOWN_S
    max_pending: int = DEFAULT_MAX_PENDING
    #: This priority and above cut off anything less urgent: "high" (crossing decisions, hazards
    #: ahead) does not wait for a "normal" hint to finish ("cannot see the floor" held "Cross now"
    #: back 3 s at a kerb, past its ttl); "urgent" = only stop warnings cut in.
    preempt_from: str = "high"
    output: str = "auto"  # auto | device | wav | null
    output_dir: str = "out/voice"
    realtime: bool = True  # wav/null sinks pace to real time (as a speaker would)
    watched: list[str] = field(default_factory=lambda: list(DEFAULT_WATCHED))
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S
    startup_grace_s: float = STARTUP_GRACE_S
    earcons: bool = True
    unknown_repeat_s: float = 4.0  # the "cannot judge" earcon repeats this often while UNKNOWN
    hazard_stale_s: float = 0.5  # no obstacles message this long: stop the hazard tone
    degraded_after_s: float = 1.0  # obstacles status not "ok" this long: say so
    #: Obstacles' head_in_view False (looking down steeply) this long: "Head height not checked.
    #: Raise your head." Longer than degraded_after_s: a glance down at the feet or a kerb (under
    #: a second) is no news, and saying it on every glance would bury the warnings that matter.
    head_not_in_view_after_s: float = 1.5
    #: ... and said again this often while the head stays down (a "said once" that expired behind
    #: other speech, or was cut off, would leave the user with nothing): 15 s is ~18 m walked.
    head_not_in_view_repeat_s: float = 15.0
    watchdog_ttl_s: float = 30.0  # "obstacle detection stopped" stays worth saying this long

    def validate(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"config [voice].backend: expected one of {list(BACKENDS)}, got {self.backend!r}")
        if self.output not in OUTPUTS:
            raise ConfigError(f"config [voice].output: expected one of {list(OUTPUTS)}, got {self.output!r}")
        if self.language not in LANGUAGES:
            raise ConfigError(f"config [voice].language: expected one of {sorted(LANGUAGES)}, got {self.language!r}")
        if self.preempt_from not in PRIORITIES:
            raise ConfigError(f"config [voice].preempt_from: expected one of {list(PRIORITIES)}, got {self.preempt_from!r}")
        if not 80 <= self.rate_wpm <= 450:
            raise ConfigError(f"config [voice].rate_wpm: expected 80..450 words per minute, got {self.rate_wpm}")
        if self.max_pending < 1:
            raise ConfigError(f"config [voice].max_pending: expected >= 1, got {self.max_pending}")
        for name in ("cooldown_s", "heartbeat_timeout_s", "startup_grace_s", "unknown_repeat_s",
                     "hazard_stale_s", "degraded_after_s", "head_not_in_view_after_s", "head_not_in_view_repeat_s",
                     "watchdog_ttl_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"config [voice].{name}: expected >= 0, got {getattr(self, name)}")
