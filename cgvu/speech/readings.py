"""How a transcript's tokens are read aloud, for forced alignment (cgvu.speech.align) and for writing
sentences to speak (cgvu.corpus.seg).

* Numbers as words: ``cardinal_words`` (1999 -> one thousand nine hundred (and) ninety nine),
  ``number_readings`` (every common way a digit string is read: cardinal, year, digit by digit,
  ordinal) and ``number_text`` (the written form, "twenty-one", "one hundred and five").
* A letter-to-sound guess for words missing from the CMU dictionary (``guess_phones``, ``G2P_RULES``).
* ``token_readings``: every reading of one token as a sequence of dictionary words ("42" ->
  forty two; "GPT" -> g p t or a guessed pronunciation).
"""

from __future__ import annotations

import itertools
import re
import unicodedata

MAX_READINGS = 12  # readings per token kept (a cartesian product of pieces can grow)

# ----------------------------------------------------------------------------------------------
# Letter-to-sound guess for words missing from the CMU dictionary
# ----------------------------------------------------------------------------------------------
# Rules are tried in order at each position of the lower-cased ASCII word; the first regex that
# matches there wins and emits its phones (CMU / ARPAbet without stress, the bundled dictionary's
# phone set). Context is expressed with look-arounds; "$" is the word end. It is a deliberately
# small rule set: enough for forced alignment, which only needs roughly the right sounds.
_V = "aeiouy"
_C = "bcdfghjklmnpqrstvwxz"
# fmt: off
G2P_RULES: tuple[tuple[str, str], ...] = (
    # silent letters and fixed clusters
    (r"^kn", "N"), (r"^wr", "R"), (r"^ps", "S"), (r"^gn", "N"), (r"mb$", "M"), (r"gh(?=t)", ""),
    (r"(?<=[aeiou])gh$", ""), (r"tion", "SH AH N"), (r"sion", "ZH AH N"), (r"ture", "CH ER"),
    (r"tch", "CH"), (r"sch", "S K"), (r"chr", "K R"), (r"ch", "CH"), (r"sh", "SH"), (r"th", "TH"),
    (r"ph", "F"), (r"wh", "W"), (r"ck", "K"), (r"ng", "NG"), (r"nk", "NG K"), (r"qu", "K W"),
    (r"x(?=$)", "K S"), (r"^x", "Z"), (r"x", "K S"),
    # vowel digraphs
    (r"eau", "OW"), (r"ee", "IY"), (r"ea", "IY"), (r"ie$", "IY"), (r"ie", "IY"), (r"ei", "EY"),
    (r"ey$", "IY"), (r"ey", "EY"), (r"ai", "EY"), (r"ay", "EY"), (r"oa", "OW"), (r"oe$", "OW"),
    (r"oo", "UW"), (r"ou", "AW"), (r"ow$", "OW"), (r"ow", "AW"), (r"oi", "OY"), (r"oy", "OY"),
    (r"au", "AO"), (r"aw", "AO"), (r"ue", "UW"), (r"ui", "UW"), (r"ew", "UW"),
    # r-coloured vowels
    (r"ar", "AA R"), (r"or", "AO R"), (r"er", "ER"), (r"ir", "ER"), (r"ur", "ER"), (r"yr", "ER"),
    # "magic e": vowel + one consonant + final e is long, the e is silent
    (rf"a(?=[{_C}]e$)", "EY"), (rf"i(?=[{_C}]e$)", "AY"), (rf"o(?=[{_C}]e$)", "OW"),
    (rf"u(?=[{_C}]e$)", "UW"), (rf"e(?=[{_C}]e$)", "IY"), (rf"(?<=[{_C}])e$", ""),
    # y: consonant at the start before a vowel, vowel elsewhere
    (r"^y(?=[aeiou])", "Y"), (r"y$", "IY"), (r"y", "IH"),
    # soft c and g
    (r"c(?=[eiy])", "S"), (r"g(?=[eiy])", "JH"),
    # double consonants sound once
    (r"bb", "B"), (r"cc", "K"), (r"dd", "D"), (r"ff", "F"), (r"gg", "G"), (r"ll", "L"), (r"mm", "M"),
    (r"nn", "N"), (r"pp", "P"), (r"rr", "R"), (r"ss", "S"), (r"tt", "T"), (r"zz", "Z"),
    # single letters
    (r"a", "AE"), (r"e", "EH"), (r"i", "IH"), (r"o", "AA"), (r"u", "AH"), (r"b", "B"), (r"c", "K"),
    (r"d", "D"), (r"f", "F"), (r"g", "G"), (r"h", "HH"), (r"j", "JH"), (r"k", "K"), (r"l", "L"),
    (r"m", "M"), (r"n", "N"), (r"p", "P"), (r"q", "K"), (r"r", "R"), (r"s", "S"), (r"t", "T"),
    (r"v", "V"), (r"w", "W"), (r"z", "Z"),
)
# fmt: on
_G2P_COMPILED = tuple((re.compile(p), ph) for p, ph in G2P_RULES)


def ascii_letters(word: str) -> str:
    """Lower-cased ASCII letters of ``word``: accents stripped ("Café" -> "cafe"), others dropped."""
    decomposed = unicodedata.normalize("NFKD", word.lower())
    return "".join(c for c in decomposed if "a" <= c <= "z")


def guess_phones(word: str) -> str:
    """Rule-based letter-to-sound guess (``G2P_RULES``): "zorblax" -> "Z AO R B L AE K S".
    Returns "" when the word has no Latin letters (e.g. another script)."""
    w = ascii_letters(word)
    phones, i = [], 0
    while i < len(w):
        for rx, ph in _G2P_COMPILED:
            m = rx.match(w, i)
            if m and m.end() > i:
                phones.extend(ph.split())
                i = m.end()
                break
        else:  # every letter a..z has a rule; anything else is skipped
            i += 1
    if not phones and w:  # e.g. a lone silent "e"
        phones = ["IY"]
    return " ".join(phones)


# ----------------------------------------------------------------------------------------------
# Numbers as words
# ----------------------------------------------------------------------------------------------
_ONES = (
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
    "fifteen sixteen seventeen eighteen nineteen"
).split()
_TENS = "_ _ twenty thirty forty fifty sixty seventy eighty ninety".split()
_SCALES = ((10**9, "billion"), (10**6, "million"), (1000, "thousand"))
_ORDINAL = {
    "one": "first",
    "two": "second",
    "three": "third",
    "five": "fifth",
    "eight": "eighth",
    "nine": "ninth",
    "twelve": "twelfth",
}


def _below_1000(n: int, use_and: bool) -> list[str]:
    words = []
    if n >= 100:
        words += [_ONES[n // 100], "hundred"]
        n %= 100
        if n and use_and:
            words.append("and")
    if n >= 20:
        words.append(_TENS[n // 10])
        n %= 10
        if n:
            words.append(_ONES[n])
    elif n or not words:
        words.append(_ONES[n])
    return words


def cardinal_words(n: int, use_and: bool = False) -> list[str]:
    """0 <= n < 10**12 as words: 1999 -> one thousand nine hundred (and) ninety nine."""
    if not 0 <= n < 10**12:
        raise ValueError(f"number out of range for words: {n}")
    words = []
    for scale, name in _SCALES:
        if n >= scale:
            words += _below_1000(n // scale, use_and) + [name]
            n %= scale
    if n or not words:
        if words and use_and and n < 100:
            words.append("and")
        words += _below_1000(n, use_and)
    return words


def _ordinal(words: list[str]) -> list[str]:
    last = words[-1]
    if last in _ORDINAL:
        last = _ORDINAL[last]
    elif last.endswith("y"):
        last = last[:-1] + "ieth"
    else:
        last += "th"
    return words[:-1] + [last]


def number_readings(digits: str, ordinal: bool = False) -> list[list[str]]:
    """Ways a digit string is read aloud: cardinal with and without "and"; four-digit numbers also
    as years ("nineteen ninety nine", "nineteen hundred ninety nine", "nineteen oh five"); leading
    zeros or very long numbers digit by digit. ``ordinal`` ("1st", "22nd") turns the last word."""
    if not digits.isdigit():
        raise ValueError(f"not a digit string: {digits!r}")
    if (len(digits) > 1 and digits[0] == "0") or len(digits) > 12:
        readings = [[_ONES[int(c)] for c in digits], [("oh" if c == "0" else _ONES[int(c)]) for c in digits]]
    else:
        n = int(digits)
        readings = [cardinal_words(n), cardinal_words(n, use_and=True)]
        hi, lo = divmod(n, 100)
        if len(digits) == 4 and not (hi % 10 == 0 and lo < 10):  # years: not 2000..2009, 1000, ...
            head = _below_1000(hi, False)
            if lo == 0:
                readings.append(head + ["hundred"])
            else:
                tail = _below_1000(lo, False)
                readings += [
                    head + (["oh"] if lo < 10 else []) + tail,
                    head + ["hundred"] + tail,
                    head + ["hundred", "and"] + tail,
                ]
    if ordinal:
        readings = [_ordinal(r) for r in readings]
    unique = []
    for r in readings:
        if r not in unique:
            unique.append(r)
    return unique


def number_text(n: int) -> str:
    """0 <= n < 10**12 written out as English prose writes it: 21 -> "twenty-one", 105 -> "one
    hundred and five" (``cardinal_words`` with "and", tens and units joined by a hyphen)."""
    words = cardinal_words(n, use_and=True)
    out = []
    for w in words:
        if out and out[-1] in _TENS[2:] and w in _ONES[1:10]:
            out[-1] += "-" + w
        else:
            out.append(w)
    return " ".join(out)


# ----------------------------------------------------------------------------------------------
# Token readings
# ----------------------------------------------------------------------------------------------
_PIECE_RE = re.compile(r"(\d+)(st|nd|rd|th)?|([^\W\d_]+(?:'[^\W\d_]+)*)", re.IGNORECASE)


def token_readings(token: str, lookup) -> tuple[list[tuple[str, ...]], dict[str, str]]:
    """Readings (tuples of dictionary words) of one text token, and the words to add to the
    dictionary for them ({word: phones}). No readings when the token cannot be pronounced.
    ``lookup(word)`` gives the dictionary's phones or None."""
    token = token.replace("\u2019", "'")
    t = token.lower()
    if lookup(t):
        return [(t,)], {}
    pieces, new = [], {}
    for m in _PIECE_RE.finditer(token):
        digits, suffix, original = m.groups()
        if digits is not None:
            pieces.append([tuple(r) for r in number_readings(digits, ordinal=suffix is not None)])
            continue
        letters = original.lower()
        plain = ascii_letters(letters)
        known = letters if lookup(letters) else plain if plain and lookup(plain) else None
        if known:
            pieces.append([(known,)])
            continue
        alts = []
        phones = guess_phones(letters)
        if phones:
            new[plain] = phones
            alts.append((plain,))
        if 0 < len(plain) <= 5 and (not set(plain) & set(_V) or original.isupper() or len(plain) <= 2):
            alts.append(tuple(plain))  # spelled out: "GPT" -> g p t (letters are dictionary words)
        if not alts:
            return [], {}
        pieces.append(alts)
    if not pieces:
        return [], {}
    readings = [tuple(itertools.chain.from_iterable(p)) for p in itertools.islice(itertools.product(*pieces), MAX_READINGS)]
    return readings, new
