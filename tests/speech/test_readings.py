"""cgvu.speech.readings: numbers read aloud and written out, the letter-to-sound guess, token readings."""

import pytest

from cgvu.speech.readings import cardinal_words, guess_phones, number_readings, number_text, token_readings


def test_number_readings():
    assert ["nineteen", "ninety", "nine"] in number_readings("1999")
    assert ["one", "thousand", "nine", "hundred", "ninety", "nine"] in number_readings("1999")
    assert number_readings("105") == [["one", "hundred", "five"], ["one", "hundred", "and", "five"]]
    assert number_readings("22", ordinal=True) == [["twenty", "second"]]
    assert number_readings("007")[0] == ["zero", "zero", "seven"]
    with pytest.raises(ValueError):
        number_readings("12a")


@pytest.mark.parametrize(
    "n, text",
    [
        (0, "zero"),
        (7, "seven"),
        (13, "thirteen"),
        (20, "twenty"),
        (21, "twenty-one"),
        (99, "ninety-nine"),
        (100, "one hundred"),
        (105, "one hundred and five"),
        (342, "three hundred and forty-two"),
        (1000, "one thousand"),
        (2021, "two thousand and twenty-one"),
    ],
)
def test_number_text_is_the_written_form(n, text):
    assert number_text(n) == text
    assert number_text(n).replace("-", " ").split() == cardinal_words(n, use_and=True)


def test_guess_phones():
    assert guess_phones("zorblax") == "Z AO R B L AE K S"
    assert guess_phones("knight").startswith("N")
    assert guess_phones("日本") == ""


def test_token_readings():
    known = {"hello": "HH AH L OW", "forty": "F AO R T IY", "two": "T UW", "g": "JH IY", "p": "P IY", "t": "T IY"}
    lookup = known.get
    assert token_readings("Hello", lookup) == ([("hello",)], {})
    assert token_readings("42", lookup)[0][0] == ("forty", "two")
    readings, new = token_readings("GPT", lookup)
    assert ("g", "p", "t") in readings and "gpt" in new  # spelled out, or guessed
    assert token_readings("日本", lookup) == ([], {})
