import pytest

from services.voice.phrases import LANGUAGES, Phrases, quantity, standard_phrases
from wayguide.errors import ConfigError


@pytest.mark.parametrize("value,unit,spoken", [
    (1.0, "m", "one metre"),
    (2.5, "m", "two and a half metres"),
    (2.7, "m", "two and a half metres"),  # rounded down: never further than it is
    (0.5, "m", "half a metre"),
    (0.2, "m", "very close"),
    (1.4, "m", "one metre"),
    (12.6, "m", "twelve metres"),
    (9.2, "s", "nine seconds"),
    (9.9, "s", "nine seconds"),  # never longer than it is
    (1.0, "s", "one second"),
    (0.4, "s", "less than a second"),
    (21, "m", "twenty-one metres"),
    (140, "m", "one hundred and forty metres"),
])
def test_quantities_as_people_say_them(value, unit, spoken):
    assert quantity(value, unit) == spoken


def test_standard_phrases_english():
    p = Phrases("en")
    assert p.stop_hazard("drop_off", "ahead", 1.0) == "Stop. Step down ahead, one metre."
    assert p.wait_vehicle("car", "left") == "Wait. Car from the left."
    assert p.cross_now(9.4) == "Cross now. Road clear for nine seconds."
    assert p.service_stopped("obstacles") == "Warning: obstacle detection stopped."
    assert p.service_back("obstacles") == "Obstacle detection is back."


def test_no_digits_or_decimals_in_standard_phrases():
    for code in LANGUAGES:
        for name, text in standard_phrases(code).items():
            assert not any(ch.isdigit() for ch in text), (code, name, text)
            assert text[0].isupper() and text.endswith("."), (code, name, text)


def test_german_table():
    p = Phrases("de")
    assert p.stop_hazard("drop_off", "ahead", 1.0) == "Stopp. Stufe abwärts vorne, ein Meter."
    assert p.cross_now(9.0) == "Jetzt gehen. Straße frei für neun Sekunden."
    assert quantity(2.5, "m", LANGUAGES["de"]) == "zweieinhalb Meter"
    assert quantity(1, "s", LANGUAGES["de"]) == "eine Sekunde"


def test_every_language_has_every_template():
    en = LANGUAGES["en"]
    for lang in LANGUAGES.values():
        assert set(lang.templates) == set(en.templates)
        assert set(lang.kinds) == set(en.kinds)
        assert set(lang.services) == set(en.services)


def test_unknown_language_is_a_config_error():
    with pytest.raises(ConfigError, match="expected one of"):
        Phrases("xx")


def test_several_services_lost_at_once_make_one_sentence():
    from services.voice.phrases import Phrases

    en = Phrases("en").services_stopped(["obstacles", "crossroad"])
    assert en.startswith("Warning: ") and " and " in en and en.endswith("stopped.")
    assert Phrases("en").services_stopped(["obstacles"]) == Phrases("en").service_stopped("obstacles")
