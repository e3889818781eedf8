"""Words the rule parser and the matcher know: tokens, synonyms, colours, relations.

Everything here is data plus a few small functions (:func:`tokenize`,
:func:`lemma`).  Parsing lives in :mod:`favor.grounding.phrase` and
:mod:`favor.grounding.llm_rules`, matching in :mod:`favor.grounding.matching`.
Multi-word entries are tuples of tokens, longest first, so that they can be
matched against token lists directly.  Lists are written as comma-separated
text to keep them readable.
"""

from __future__ import annotations

import re
import unicodedata


def _phrases(text: str) -> tuple[tuple[str, ...], ...]:
    """ "a b, c" → (("a", "b"), ("c",)), longest first."""
    items = {tuple(p.split()) for p in text.replace("\n", " ").split(",") if p.strip()}
    return tuple(sorted(items, key=lambda p: (-len(p), p)))


def _pairs(text: str) -> tuple[tuple[tuple[str, ...], str], ...]:
    """ "on top of=on, next to=next_to" → ((("on", "top", "of"), "on"), …), longest phrase first."""
    items = {}
    for entry in text.replace("\n", " ").split(","):
        if entry.strip():
            phrase, label = entry.split("=")
            items[tuple(phrase.split())] = label.strip()
    return tuple(sorted(items.items(), key=lambda kv: (-len(kv[0]), kv[0])))


def _words(text: str) -> frozenset[str]:
    return frozenset(text.replace(",", " ").split())


def _mapping(text: str) -> dict[str, str]:
    """ "a=b, c=d" → {"a": "b", "c": "d"}."""
    return {k.strip(): v.strip() for k, v in (e.split("=") for e in text.replace("\n", " ").split(",") if e.strip())}


_CONTRACTIONS = _mapping(
    """
    i'd=i would, you'd=you would, we'd=we would, i'm=i am, it's=it is, that's=that is, what's=what is, let's=let
    us, don't=do not, doesn't=does not, can't=cannot, won't=will not, wouldn't=would not, i've=i have,
    you're=you are, there's=there is, here's=here is, it'll=it will, we're=we are, they're=they are, isn't=is
    not, aren't=are not, couldn't=could not, shouldn't=should not
"""
)
_TOKEN = re.compile(r"[a-z0-9]+|[.,;!?]")
BOUNDARY_PUNCT = frozenset({".", ";", "!", "?"})


def tokenize(text: str) -> list[str]:
    """Lower-case word tokens; ``. ; ! ?`` and ``,`` kept as their own tokens."""
    text = unicodedata.normalize("NFKC", text).lower()
    text = text.replace("’", "'").replace("‘", "'").replace("`", "'")
    text = re.sub(r"[a-z]+'[a-z]+", lambda m: _CONTRACTIONS.get(m.group(0), m.group(0)), text)
    text = re.sub(r"'s\b", "", text)  # possessive: "the table's left side" -> "the table left side"
    text = text.replace("-", " ").replace("_", " ").replace("/", " ")
    return _TOKEN.findall(text)


_IRREGULAR_PLURALS = _mapping(
    """
    knives=knife, glasses=glass, boxes=box, dishes=dish, matches=match, leaves=leaf, shelves=shelf, loaves=loaf,
    mice=mouse, people=person, tomatoes=tomato, potatoes=potato, candies=candy, cherries=cherry,
    batteries=battery, berries=berry, strawberries=strawberry, jars=jar, benches=bench, pitches=pitch,
    peaches=peach, radios=radio
"""
)
_NOT_PLURAL = _words(
    """
    across, afterwards, always, atlas, backwards, besides, bus, cactus, canvas, chess, class, dress, glass,
    glasses, grass, has, headphones, hummus, is, its, jeans, lens, less, lettuce, mattress, news, pass, perhaps,
    pliers, plus, press, scissors, series, sideways, species, thanks, this, tongs, towards, upwards, us, vase,
    was, whereas
"""
)


def lemma(word: str) -> str:
    """Singular form of a plural noun (good enough for object names), else the word."""
    if word in _IRREGULAR_PLURALS:
        return _IRREGULAR_PLURALS[word]
    if word in _NOT_PLURAL or len(word) <= 3 or not word.endswith("s") or word.endswith("ss"):
        return word
    if word.endswith("ies"):
        return word[:-3] + "y"
    if word.endswith(("ches", "shes", "xes", "sses", "zes")):
        return word[:-2]
    return word[:-1]


def is_plural(word: str) -> bool:
    return lemma(word) != word


# --- instruction scaffolding ------------------------------------------------------------------

POLITE_PREFIXES = _phrases(
    """
    after that, afterwards, also, and, are you able to, assistant, avatar, be so kind as to, can i ask you to,
    can you, can you kindly, can you please, carefully, could i ask you to, could you, could you kindly, could
    you possibly, do me a favor, do me a favor and, do me a favour, do me a favour and, ensure, ensure that,
    finally, first, first of all, firstly, gently, go ahead and, hello, help me, hey, hi, how about you, i need,
    i need to, i need you to, i think, i want, i want to, i want you to, i would appreciate it if you could, i
    would appreciate it if you would, i would like, i would like it if you could, i would like to, i would like
    you to, i would love, i would love you to, if you can, if you could, is it possible to, it would be great if
    you could, it would be nice if you could, just, kindly, lastly, let us, make sure, make sure that, maybe,
    next, now, ok, okay, perhaps, please, pls, plz, quickly, robot, second, secondly, see that, so, then, third,
    time to, try to, we need to, we should, we want, why not, will you, would it be possible to, would you,
    would you be able to, would you be so kind as to, would you kindly, would you mind, you, you can, you could,
    you should
"""
)
POLITE_SUFFIXES = _phrases(
    """
    again, as well, carefully, could you, for me, for me please, gently, if possible, if that is ok, if that is
    okay, if you can, if you could, if you do not mind, if you would, now, ok, okay, please, please and thank
    you, quickly, right now, thank you, thank you very much, thanks, thanks a lot, too, when you can, will you,
    would you
"""
)
VERBS = _phrases(
    """
    arrange, bring, carry, deposit, drop, fetch, get, give, go and place, go and put, go put, grab, grab and
    put, hand, have, keep, lay, lay down, leave, lift, make, move, move over, moving, park, pass, pick, pick up,
    pick up and place, pick up and put, place, placing, pop, position, push, put, put down, putting, rearrange,
    relocate, reposition, rest, return, set, set down, set up, shift, slide, stack, stand, stash, stick, store,
    take, take and put, throw, toss, transfer, drag, nudge, shove, scoot, pull, roll, glide, push over, slide
    over, move over to
"""
)
"""Verb phrases that start a command; the longest match is removed."""
PICK_VERBS = _words("collect fetch get grab hold lift pick seize take")
VERB_WORDS = frozenset(w for v in VERBS for w in v) | PICK_VERBS
PARTICLES = _words("across along around away back down off out over up")
LINKING_SUFFIXES = _phrases(
    """
    and drop it, and lay it, and lay it down, and leave it, and move it, and place it, and place them, and put
    it, and put it down, and put them, and rest it, and set it, and set it down, and stack it, and stand it, and
    then place it, and then put it, are, away, back, back to, be, belong, belongs, can be, can go, carefully,
    down, down to, end up, ends up, from where it is, gently, get put, gets put, go, goes, has to be, have to
    be, is, is moved, is placed, is put, lying, moved, must be, must go, need to be, needs to be, over, over to,
    placed, put, rest, resting, rests, set, should be, should end up, should go, should sit, should stand, sit,
    sits, sitting, so, so it, so it ends up, so it is, so it rests, so it sits, so it stands, so that, so that
    it, so that it ends up, so that it is, so that it rests, so that it sits, so that it stands, so that they
    are, so they are, so they stand, stand, standing, stands, such that it is, such that it stands, then place
    it, then put it, to be, to end up, to go, to land, to move, to rest, to sit, to stand, to stay, up, up to,
    will be, a bit, a little, a little bit, slightly, a bit more, a little more, more, further, somewhat, just,
    instead, over there, right away, as well, too
"""
)
"""Words between the object and the destination that say "so that it ends up"."""
DETERMINERS = _words("a an any her his its my our some that the their these this those your")
PRONOUNS = _words("it one ones that them these they this those")
OBJECT_PRONOUNS = _words("it that them these they this those")
SELF_WORDS = _words("me myself person us user you yourself")
QUANTIFIERS = {"both": "both", "all": "all", "each": "all", "every": "all", "two": "both"}
ORDINALS = {"first": 0, "second": 1, "third": 2, "fourth": 3, "fifth": 4, "last": -1}
OTHER_WORDS = _words("another different else other remaining")
STOPWORDS = _words(
    """
    a, an, and, at, bit, color, colored, colour, coloured, for, here, in, is, it, item, just, kind, little,
    looking, object, of, on, one, or, over, quite, really, right, some, sort, that, the, there, thing, to, type,
    very, which, with
"""
)

# --- attributes -----------------------------------------------------------------------------

COLOR_WORDS: dict[str, tuple[float, float, float]] = {
    "red": (0.8, 0.1, 0.1),
    "green": (0.1, 0.6, 0.2),
    "blue": (0.15, 0.25, 0.8),
    "yellow": (0.95, 0.85, 0.1),
    "orange": (1.0, 0.55, 0.0),
    "purple": (0.5, 0.2, 0.6),
    "violet": (0.5, 0.2, 0.7),
    "pink": (0.95, 0.5, 0.7),
    "white": (0.95, 0.95, 0.95),
    "black": (0.05, 0.05, 0.05),
    "grey": (0.5, 0.5, 0.5),
    "gray": (0.5, 0.5, 0.5),
    "brown": (0.5, 0.3, 0.15),
    "beige": (0.9, 0.85, 0.7),
    "cream": (0.95, 0.92, 0.8),
    "silver": (0.75, 0.75, 0.78),
    "gold": (0.85, 0.7, 0.2),
    "golden": (0.85, 0.7, 0.2),
    "tan": (0.8, 0.65, 0.45),
    "maroon": (0.5, 0.05, 0.1),
    "navy": (0.05, 0.1, 0.4),
    "teal": (0.0, 0.5, 0.5),
    "turquoise": (0.2, 0.8, 0.8),
    "cyan": (0.1, 0.8, 0.9),
    "magenta": (0.8, 0.1, 0.7),
    "crimson": (0.75, 0.05, 0.2),
    "lime": (0.5, 0.9, 0.2),
    "olive": (0.45, 0.45, 0.1),
    "ivory": (0.98, 0.97, 0.9),
    "clear": (0.85, 0.9, 0.95),
    "transparent": (0.85, 0.9, 0.95),
}
"""Colour words and a prototype RGB each."""
COLOR_NOUNS = _words("cream gold lime olive orange silver")
"""Colour words that are also nouns in a tabletop scene ("the orange", "the lime")."""
COLOR_SHADES = _words("bright dark deep light pale")
COLOR_CANON = _mapping(
    """
    reddish=red, greenish=green, bluish=blue, blueish=blue, yellowish=yellow, whitish=white, blackish=black,
    brownish=brown, pinkish=pink, greyish=grey, grayish=gray, purplish=purple, orangish=orange, orangey=orange
"""
)
"""Colour words with a suffix → the colour they name."""
MATERIALS: dict[str, str] = _mapping(
    """
    glass=glass, glassy=glass, crystal=glass, ceramic=ceramic, porcelain=ceramic, china=ceramic, clay=ceramic,
    stoneware=ceramic, plastic=plastic, metal=metal, metallic=metal, steel=metal, stainless=metal,
    aluminium=metal, aluminum=metal, iron=metal, copper=metal, tin=metal, chrome=metal, wooden=wood, wood=wood,
    timber=wood, bamboo=wood, wicker=wood, paper=paper, cardboard=paper, carton=paper, leather=fabric,
    fabric=fabric, cotton=fabric, cloth=fabric, wool=fabric, stone=stone, marble=stone, rubber=rubber,
    silicone=rubber
"""
)
"""Material words → material class."""
SIZE_WORDS: dict[str, tuple[str, int]] = {
    k: (v[:-1], 1 if v.endswith("+") else -1)
    for k, v in _mapping(
        """
        big=volume+, large=volume+, huge=volume+, giant=volume+, bigger=volume+, biggest=volume+,
        larger=volume+, largest=volume+, small=volume-, little=volume-, tiny=volume-, mini=volume-,
        smaller=volume-, smallest=volume-, tall=height+, taller=height+, tallest=height+, high=height+,
        short=height-, shorter=height-, shortest=height-, low=height-, long=length+, longer=length+,
        longest=length+, wide=width+, wider=width+, widest=width+, narrow=width-, thin=thickness-,
        thick=thickness+, flat=thickness-, thicker=thickness+, thinner=thickness-
"""
    ).items()
}
"""Size words → (measure, +1 bigger / -1 smaller)."""
SPATIAL_WORDS: dict[str, str] = _mapping(
    """
    left=left, leftmost=left, right=right, rightmost=right, front=front, nearest=near, closest=near, near=near,
    nearer=near, closer=near, close=near, back=back, rear=back, far=far, farthest=far, furthest=far,
    farther=far, further=far, middle=middle, central=middle, center=middle, centre=middle, centered=middle,
    centred=middle
"""
)
"""Spatial adjectives for choosing among candidates, in the avatar's frame."""

# --- nouns ----------------------------------------------------------------------------------

SYNONYMS: tuple[frozenset[str], ...] = tuple(
    frozenset(line.split())
    for line in """
    coffeecup cup mug teacup tumbler
    microwave oven
    beverage can coke cola drink pop soda soft tin
    bottle flask
    cellphone handset iphone mobile phone smartphone telephone
    clicker control controller remote
    book hardback hardcover journal magazine notebook novel paperback textbook
    computer display monitor screen
    bench counter countertop desk table tabletop workbench worktop
    holder rack stand
    dish plate platter saucer
    basin bowl
    canister container jar pot
    lamp light
    platter tray
    box carton case crate package
    beaker glass tumbler
    ledge shelf shelving
    buffet cabinet credenza cupboard dresser sideboard
    vase
    candle
    apple
    clementine mandarin orange tangerine
    spoon teaspoon
    fork
    knife
    basket bin
    marker pen pencil
    keyboard
    mouse
    computer laptop notebook
    glasses spectacles
    milk
    cereal
    napkin tissue
    banana
    bread loaf
    kettle teapot
    pan skillet
""".splitlines()
    if line.strip()
)
"""Groups of words that name the same kind of thing."""
HYPERNYMS: dict[str, frozenset[str]] = {
    "fruit": _words("apple banana grape lemon lime orange peach pear plum tangerine"),
    "drink": _words("bottle can coffee cup glass juice milk mug soda wine"),
    "beverage": _words("bottle can coffee juice milk soda wine"),
    "dish": _words("bowl plate saucer"),
    "dishware": _words("bowl cup mug plate saucer"),
    "tableware": _words("bowl cup fork knife mug plate spoon"),
    "cutlery": _words("fork knife spoon"),
    "utensil": _words("fork knife ladle spatula spoon whisk"),
    "silverware": _words("fork knife spoon"),
    "flatware": _words("fork knife spoon"),
    "container": _words("basket beaker bin bottle bowl box caddy can carton cup flask glass jar mug pot tray vase"),
    "glassware": _words("beaker bottle flask glass jar vase"),
    "vessel": _words("beaker bottle bowl flask glass jar vase"),
    "device": _words("keyboard laptop monitor mouse phone remote"),
    "gadget": _words("phone remote"),
    "furniture": _words("bench cabinet counter desk shelf sideboard table"),
    "surface": _words("bench counter desk shelf sideboard table tray"),
    "food": _words("apple banana bread cereal milk orange"),
    "decoration": _words("candle lamp vase"),
}
"""A general word and the specific words it covers (scored lower than a synonym)."""
GENERIC_NOUNS = _words(
    """
    item, object, one, ones, piece, something, stuff, thing
"""
)
SURFACE_WORDS = frozenset({"shelf", "sideboard", "cabinet", "dresser", "ledge"})
"""With MAIN_SUPPORT_WORDS: "on the table next to X" means next to X (the table needs no picking out)."""
MAIN_SUPPORT_WORDS = _words(
    """
    bench, counter, countertop, desk, furniture, surface, table, tabletop, top, workbench, worktop
"""
)
"""Words for the main support when the scene names it differently ("the table" on a sideboard)."""
CONTAINER_WORDS = _words(
    """
    basket, bin, bowl, box, bucket, caddy, carton, case, compartment, container, crate, cup, drawer, jar, mug,
    pan, pot, tray, vase
"""
)
"""Things one puts objects *in* ("move the apple to the bowl" means in)."""
NON_OBJECTS = _words(
    """
    air, ceiling, corner, door, floor, ground, room, wall, window
"""
)


def synonyms_of(word: str) -> frozenset[str]:
    """Words that name the same kind of thing as ``word`` (excluding itself)."""
    out: set[str] = set()
    for group in SYNONYMS:
        if word in group:
            out |= group
    out.discard(word)
    return frozenset(out)


# --- relations ------------------------------------------------------------------------------

RELATION_PHRASES = _pairs(
    """
    above=on, adjacent to=next_to, against=next_to, ahead of=in_front_of, along with=next_to, alongside=next_to,
    among=between, amongst=between, at the back of=behind, at the left of=left_of, at the rear of=behind, at the
    right of=right_of, atop=on, back of=behind, behind=behind, below=under, beneath=under, beside=next_to,
    besides=next_to, between=between, beyond=behind, by the side of=next_to, by=next_to, close beside=next_to,
    close by=next_to, close to=next_to, closer to=next_to, directly behind=behind, directly in front
    of=in_front_of, immediately left of=left_of, immediately right of=right_of, in back of=behind, in
    between=between, in front of=in_front_of, in the back of=behind, in the front of=in_front_of, in to=in,
    in=in, inside of=in, inside=in, into=in, just behind=behind, just in front of=in_front_of, just left
    of=left_of, just right of=right_of, left of=left_of, leftward of=left_of, near to=next_to, near=next_to,
    nearby=next_to, nearer to=next_to, next door to=next_to, next to=next_to, on the far side of=behind, on the
    left hand side of=left_of, on the left of=left_of, on the near side of=in_front_of, on the right hand side
    of=right_of, on the right of=right_of, on the surface of=on, on the top of=on, on the top side of=on, on the
    upper side of=on, on to=on, on top of=on, on=on, onto the=on, onto=on, over on=on, over to=to, right
    behind=behind, right beside=next_to, right by=next_to, right in front of=in_front_of, right next to=next_to,
    right of=right_of, to the back of=behind, to the front of=in_front_of, to the front side of=in_front_of,
    at the front of=in_front_of, in the front side of=in_front_of, to the near side of=in_front_of, to the far
    side of=behind, to the left hand side of=left_of, to the left of=left_of, to the
    left side of=left_of, to the rear of=behind, to the right hand side of=right_of, to the right of=right_of,
    to the right side of=right_of, to=to, at=to, together with=next_to, toward=to, towards=to, under=under,
    underneath=under, up against=next_to, up on=on, up onto=on, upon=on, within=in
"""
)
"""Destination phrases → relation.  ``to`` alone means "on" or "in" by the reference's kind."""
DIRECTIONAL_RELATIONS = {"left_of": "left", "right_of": "right", "in_front_of": "front", "behind": "back"}
UNSUPPORTED_RELATIONS = {
    "under": "nothing can be placed under another object: every placement rests on a top surface",
}
LOCATIVE_QUALIFIERS = _pairs(
    """
    at the back of=behind, at the front of=in_front_of, at the left of=left_of, at the right of=right_of,
    behind=behind, below=under, beside=next_to, by=next_to, close to=next_to, closest to=nearest,
    closest=nearest, farthest from=farthest, from=on, furthest from=farthest, having=with, in front
    of=in_front_of, in=in, inside=in, left of=left_of, lying on=on, near=next_to, nearest to=nearest,
    nearest=nearest, next to=next_to, off=on, on the left of=left_of, on the left side of=left_of, on the right
    of=right_of, on the right side of=right_of, on top of=on, on=on, resting on=on, right of=right_of, sitting
    on=on, standing on=on, that has=with, to the left of=left_of, to the left side of=left_of, to the right
    of=right_of, to the right side of=right_of, under=under, underneath=under, with=with
"""
)
"""Prepositions that may start a qualifier inside a noun phrase ("the mug near the plate")."""

# --- regions of a support, in the avatar's frame ---------------------------------------------

REGION_NAMES = (
    "left",
    "right",
    "front",
    "back",
    "center",
    "front_left",
    "front_right",
    "back_left",
    "back_right",
    "front_edge",
    "back_edge",
    "left_edge",
    "right_edge",
    "corner",
    "side",
    "edge",
)
REGION_ALIASES = {"centre": "center", "middle": "center", "near": "front", "far": "back", "rear": "back"}
REGION_WORDS: dict[str, str] = _mapping(
    """
    left=left, leftmost=left, right=right, rightmost=right, front=front, near=front, nearest=front,
    closest=front, close=front, bottom=front, lower=front, back=back, rear=back, far=back, farthest=back,
    furthest=back, top=back, upper=back, middle=center, center=center, centre=center, central=center
"""
)
REGION_KINDS = _words(
    """
    area, border, corner, edge, end, half, hand, part, portion, quarter, region, rim, section, side, spot, zone
"""
)
REGION_PREPOSITIONS = _phrases(
    """
    along, at, by, close to, closer to, down on, in, in the direction of, into, near, nearer, nearer to, next
    to, off to, on, on to, onto, out on, over at, over on, over to, right at, right in, somewhere at, somewhere
    in, somewhere on, to, toward, towards, up
"""
)
