"""Short, consistent phrases, with numbers and units spoken the way people speak them.

Pure module. One table per language (English first, German as the second table that shows the
shape); every phrase a service wants said should come from here so the same situation always
sounds the same: "Stop. Step down ahead, one metre.", "Wait. Car from the left.",
"Cross now. Road clear for nine seconds.".

Numbers are rounded to what a listener can use while walking, and always *down*: a hazard at
1.4 m is "one metre" (never further than it is), a road clear for 9.8 s is "nine seconds" (never
longer than it is). Distances below ``HALF_STEP_LIMIT_M`` go in half metres, beyond it in whole
metres; times in whole seconds. Nobody needs "two point three seven metres" read to them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from wayguide.errors import ConfigError

#: Below this distance, distances are said to the nearest half metre ("two and a half metres");
#: above it, to the nearest metre (a half metre is below what matters at that range).
HALF_STEP_LIMIT_M = 5.0
#: Below this, the distance is not a useful number any more: "very close".
VERY_CLOSE_M = 0.4
#: Above this, numbers are left as digits (espeak reads them); nothing we say gets there.
MAX_SPOKEN_INT = 999
#: Rounding down must not turn 1.0 (stored as 0.99999...) into "half a metre".
ROUND_EPS = 1e-6


@dataclass(frozen=True)
class Language:
    """One language's table: number words, unit words and phrase templates."""

    code: str
    espeak_voice: str
    ones: tuple[str, ...]  # 0..19
    tens: tuple[str, ...]  # 20, 30, ... 90 at index 2..9
    hundred: str
    and_word: str
    half_a: str  # "half a metre"
    and_a_half: str  # "{n} and a half"
    very_close: str
    under_a_second: str
    units: dict[str, tuple[str, str]]  # unit -> (singular, plural)
    templates: dict[str, str]
    kinds: dict[str, str]
    sectors: dict[str, str]
    sides: dict[str, str]
    vehicles: dict[str, str]
    services: dict[str, str]
    statuses: dict[str, str] = field(default_factory=dict)

    def integer(self, n: int) -> str:
        if n < 0:
            return "minus " + self.integer(-n)
        if n < 20:
            return self.ones[n]
        if n < 100:
            t, o = divmod(n, 10)
            return self.tens[t] if o == 0 else self._join_tens(t, o)
        if n <= MAX_SPOKEN_INT:
            h, rest = divmod(n, 100)
            head = f"{self.ones[h]} {self.hundred}"
            return head if rest == 0 else f"{head} {self.and_word} {self.integer(rest)}".replace("  ", " ")
        return str(n)

    def _join_tens(self, t: int, o: int) -> str:
        if self.code == "de":  # "einundzwanzig": ones first
            one = "ein" if o == 1 else self.ones[o]
            return f"{one}und{self.tens[t]}"
        return f"{self.tens[t]}-{self.ones[o]}"


ENGLISH = Language(
    code="en",
    espeak_voice="en-us",
    ones=("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
          "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen", "eighteen",
          "nineteen"),
    tens=("", "", "twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety"),
    hundred="hundred",
    and_word="and",
    half_a="half a {unit}",
    and_a_half="{n} and a half {units}",
    very_close="very close",
    under_a_second="less than a second",
    units={"m": ("metre", "metres"), "s": ("second", "seconds"), "min": ("minute", "minutes"),
           "deg": ("degree", "degrees")},
    templates={
        "stop_hazard": "Stop. {kind} {sector}, {distance}.",
        "caution_hazard": "{kind} {sector}, {distance}.",
        "wait_vehicle": "Wait. {vehicle} from the {side}.",
        "wait_vehicle_towards": "Wait. {vehicle} coming towards you.",
        "wait": "Wait.",
        "cross_now": "Cross now. Road clear for {time}.",
        "cannot_judge": "Cannot judge the road. Wait.",
        "no_road": "No road in view.",
        "crossing_progress": "Keep going. {distance} to go.",
        "arrived": "You have crossed.",
        "veer": "Veering {side}. Turn {correction}.",
        "walked": "Walked {distance}.",
        "service_stopped": "Warning: {service} stopped.",
        "services_stopped": "Warning: {services} stopped.",
        "list_and": "and",
        "service_back": "{service_cap} is back.",
        "service_missing": "Warning: {service} is not running.",
        "service_degraded": "Warning: {service}: {status}.",
        "service_ok": "{service_cap} working again.",
        "head_not_in_view": "Head height not checked. Raise your head.",
    },
    kinds={"obstacle": "Obstacle", "drop_off": "Step down", "overhang": "Overhead obstacle",
           "wall": "Wall", "unknown": "Something", "step_up": "Step up"},
    sectors={"ahead": "ahead", "left": "on the left", "right": "on the right"},
    sides={"left": "left", "right": "right"},
    vehicles={"car": "Car", "truck": "Truck", "bus": "Bus", "motorcycle": "Motorbike",
              "bicycle": "Bicycle", "vehicle": "Vehicle"},
    services={"obstacles": "obstacle detection", "crossroad": "the crossing assistant",
              "odometry": "distance tracking", "capture": "the camera", "voice": "the voice"},
    statuses={"no_depth": "no depth image", "imu_stale": "motion sensor late",
              "no_imu": "no motion sensor", "floor_not_in_view": "cannot see the floor",
              "uncalibrated": "not calibrated"},
)

GERMAN = Language(
    code="de",
    espeak_voice="de",
    ones=("null", "eins", "zwei", "drei", "vier", "fünf", "sechs", "sieben", "acht", "neun", "zehn",
          "elf", "zwölf", "dreizehn", "vierzehn", "fünfzehn", "sechzehn", "siebzehn", "achtzehn",
          "neunzehn"),
    tens=("", "", "zwanzig", "dreißig", "vierzig", "fünfzig", "sechzig", "siebzig", "achtzig", "neunzig"),
    hundred="hundert",
    and_word="",
    half_a="einen halben {unit}",
    and_a_half="{n}einhalb {units}",
    very_close="sehr nah",
    under_a_second="weniger als eine Sekunde",
    units={"m": ("Meter", "Meter"), "s": ("Sekunde", "Sekunden"), "min": ("Minute", "Minuten"),
           "deg": ("Grad", "Grad")},
    templates={
        "stop_hazard": "Stopp. {kind} {sector}, {distance}.",
        "caution_hazard": "{kind} {sector}, {distance}.",
        "wait_vehicle": "Warten. {vehicle} von {side}.",
        "wait_vehicle_towards": "Warten. {vehicle} kommt auf dich zu.",
        "wait": "Warten.",
        "cross_now": "Jetzt gehen. Straße frei für {time}.",
        "cannot_judge": "Straße nicht beurteilbar. Warten.",
        "no_road": "Keine Straße in Sicht.",
        "crossing_progress": "Weiter. Noch {distance}.",
        "arrived": "Straße überquert.",
        "veer": "Du kommst nach {side} ab. {correction} halten.",
        "walked": "{distance} gegangen.",
        "service_stopped": "Achtung: {service} ausgefallen.",
        "services_stopped": "Achtung: {services} ausgefallen.",
        "list_and": "und",
        "service_back": "{service_cap} wieder da.",
        "service_missing": "Achtung: {service} läuft nicht.",
        "service_degraded": "Achtung: {service}: {status}.",
        "service_ok": "{service_cap} funktioniert wieder.",
        "head_not_in_view": "Kopfhöhe nicht geprüft. Kopf heben.",
    },
    kinds={"obstacle": "Hindernis", "drop_off": "Stufe abwärts", "overhang": "Hindernis auf Kopfhöhe",
           "wall": "Wand", "unknown": "Etwas", "step_up": "Stufe aufwärts"},
    sectors={"ahead": "vorne", "left": "links", "right": "rechts"},
    sides={"left": "links", "right": "rechts"},
    vehicles={"car": "Auto", "truck": "Lastwagen", "bus": "Bus", "motorcycle": "Motorrad",
              "bicycle": "Fahrrad", "vehicle": "Fahrzeug"},
    services={"obstacles": "Hinderniserkennung", "crossroad": "Überquerungshilfe",
              "odometry": "Wegmessung", "capture": "Kamera", "voice": "Sprache"},
    statuses={"no_depth": "kein Tiefenbild", "imu_stale": "Bewegungssensor verspätet",
              "no_imu": "kein Bewegungssensor", "floor_not_in_view": "Boden nicht sichtbar",
              "uncalibrated": "nicht kalibriert"},
)

LANGUAGES: dict[str, Language] = {"en": ENGLISH, "de": GERMAN}


def language(code: str) -> Language:
    lang = LANGUAGES.get(code)
    if lang is None:
        raise ConfigError(f"voice language: expected one of {sorted(LANGUAGES)}, got {code!r}")
    return lang


def _german_one(lang: Language, n_text: str, unit: str) -> str:
    # "ein Meter", "eine Sekunde" (not "eins Meter")
    if lang.code == "de" and n_text == "eins":
        return "eine" if unit in ("s", "min") else "ein"
    return n_text


def quantity(value: float, unit: str, lang: Language = ENGLISH) -> str:
    """``2.5, "m"`` -> "two and a half metres"; ``9.2, "s"`` -> "nine seconds"; ``1, "m"`` -> "one metre"."""
    if unit not in lang.units:
        raise ValueError(f"quantity unit: expected one of {sorted(lang.units)}, got {unit!r}")
    if not math.isfinite(value):
        raise ValueError(f"quantity value: expected a finite number, got {value}")
    singular, plural = lang.units[unit]
    if unit == "m" and value < VERY_CLOSE_M:
        return lang.very_close
    if unit == "m" and value < HALF_STEP_LIMIT_M:
        halves = max(1, int(math.floor(value * 2 + ROUND_EPS)))  # down to a half, at least a half
        whole, half = divmod(halves, 2)
    else:
        whole, half = int(math.floor(value + ROUND_EPS)), 0
    if unit == "s" and whole == 0:
        return lang.under_a_second
    if whole == 0 and half:
        return lang.half_a.format(unit=singular)
    n_text = _german_one(lang, lang.integer(whole), unit)
    if half:
        if lang.code == "de":
            n_text = "ein" if whole == 1 else lang.integer(whole)
        return lang.and_a_half.format(n=n_text, units=plural)
    return f"{n_text} {singular if whole == 1 else plural}"


def side_of_bearing(bearing_deg: float) -> str:
    """Bearing convention of the whole project: positive is to the right (camera x right)."""
    return "right" if bearing_deg > 0 else "left"


class Phrases:
    """Phrase builder for one language."""

    def __init__(self, code: str = "en") -> None:
        self.lang = language(code)

    def _t(self, name: str, **kw: str) -> str:
        text = self.lang.templates[name].format(**kw)
        return text[:1].upper() + text[1:]

    def distance(self, distance_m: float) -> str:
        return quantity(distance_m, "m", self.lang)

    def seconds(self, time_s: float) -> str:
        return quantity(time_s, "s", self.lang)

    def stop_hazard(self, kind: str, sector: str, distance_m: float) -> str:
        return self._t("stop_hazard", kind=self.lang.kinds.get(kind, self.lang.kinds["unknown"]),
                       sector=self.lang.sectors.get(sector, sector), distance=self.distance(distance_m))

    def caution_hazard(self, kind: str, sector: str, distance_m: float) -> str:
        return self._t("caution_hazard", kind=self.lang.kinds.get(kind, self.lang.kinds["unknown"]),
                       sector=self.lang.sectors.get(sector, sector), distance=self.distance(distance_m))

    def wait_vehicle(self, vehicle: str = "car", side: str | None = None) -> str:
        name = self.lang.vehicles.get(vehicle, self.lang.vehicles["vehicle"])
        if side is None:
            return self._t("wait_vehicle_towards", vehicle=name)
        return self._t("wait_vehicle", vehicle=name, side=self.lang.sides[side])

    def cross_now(self, clear_for_s: float) -> str:
        return self._t("cross_now", time=self.seconds(clear_for_s))

    def cannot_judge(self) -> str:
        return self._t("cannot_judge")

    def wait(self) -> str:
        return self._t("wait")

    def no_road(self) -> str:
        return self._t("no_road")

    def crossing_progress(self, remaining_m: float) -> str:
        return self._t("crossing_progress", distance=self.distance(remaining_m))

    def arrived(self) -> str:
        return self._t("arrived")

    def walked(self, distance_m: float) -> str:
        return self._t("walked", distance=self.distance(distance_m))

    def _service(self, service: str) -> str:
        return self.lang.services.get(service, service)

    def service_stopped(self, service: str) -> str:
        return self._t("service_stopped", service=self._service(service))

    def services_stopped(self, services: list[str]) -> str:
        """One sentence for several services lost at once (a cut link takes them all)."""
        names = [self._service(s) for s in services]
        joined = ", ".join(names[:-1]) + f" {self.lang.templates['list_and']} " + names[-1] if len(names) > 1 else names[0]
        return self._t("services_stopped", services=joined)

    def service_back(self, service: str) -> str:
        name = self._service(service)
        return self._t("service_back", service_cap=name[:1].upper() + name[1:])

    def service_missing(self, service: str) -> str:
        return self._t("service_missing", service=self._service(service))

    def service_degraded(self, service: str, status: str) -> str:
        return self._t("service_degraded", service=self._service(service),
                       status=self.lang.statuses.get(status, status.replace("_", " ")))

    def service_ok(self, service: str) -> str:
        name = self._service(service)
        return self._t("service_ok", service_cap=name[:1].upper() + name[1:])

    def head_not_in_view(self) -> str:
        """Looking down steeply: what hangs at head height ahead is out of the camera's view."""
        return self._t("head_not_in_view")


def standard_phrases(code: str = "en") -> dict[str, str]:
    """The phrases a person should listen to (bench writes them as sound files)."""
    p = Phrases(code)
    return {
        "stop_step_down_1m": p.stop_hazard("drop_off", "ahead", 1.0),
        "stop_obstacle_2_5m": p.stop_hazard("obstacle", "ahead", 2.5),
        "overhang_left_half_m": p.stop_hazard("overhang", "left", 0.5),
        "wait_car_left": p.wait_vehicle("car", "left"),
        "wait_car_towards": p.wait_vehicle("car", None),
        "cross_now_9s": p.cross_now(9.2),
        "cannot_judge": p.cannot_judge(),
        "walked_20m": p.walked(20.0),
        "obstacles_stopped": p.service_stopped("obstacles"),
        "obstacles_back": p.service_back("obstacles"),
        "floor_not_in_view": p.service_degraded("obstacles", "floor_not_in_view"),
        "head_not_in_view": p.head_not_in_view(),
    }
