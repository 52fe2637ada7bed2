"""A study file: what a lab runs with the live assistant, typed and validated like the presets.

    name: kitchen-pilot
    env: kitchen                       # a preset name or a YAML path (relative to this file)
    conditions:                        # each a method and, where it needs one, its checkpoint
      - {name: blrhac, method: blrhac, checkpoint: ../results/kitchen/models/transformer-prior/best.pt}
      - {name: linear, method: linear}
    assignment: between                # between (one condition each, balanced) or within (all, counterbalanced)
    episodes: 6                        # scored episodes per condition
    practice_episodes: 1               # a session of its own first, with the first condition; never analysed
    racks: drawn                       # or a list of racks (object types), episode k of a part takes racks[k % n]
    consent: "..."                     # shown first; the participant agrees or declines
    instructions: "..."
    questionnaire:                     # optional, after the last episode
      - {id: helpful, text: "The assistant was helpful.", kind: likert}
      - {id: comments, text: "Anything else?", kind: text}
    completion_code: C0FFEE            # shown at the end (what crowd platforms ask for), or per_participant
    platform:                          # optional: how a crowd platform's link names the participant
      id_parameter: PROLIFIC_PID       # the URL parameter holding their id (default participant)
      parameters: [STUDY_ID, SESSION_ID]   # other URL parameters stored with them
      completion_url: https://app.prolific.com/submissions/complete?cc={code}   # optional redirect at the end
    abandoned_after_minutes: 60        # no recorded action for this long: their place in the balancing is freed
    show_accuracy: true                # the page shows the assistant's accuracy after each episode
    calibration: {person: {pick: uniform}}   # the simulated people an asking condition's threshold is set on

A participant's *plan* is a list of :class:`Part`: the practice (when asked for), then one part per condition
in the participant's order. ``serve.py env=... checkpoint=...`` without a study file serves
:meth:`Study.single`: one condition, no consent, instructions or questionnaire, open-ended episodes.
"""

from __future__ import annotations

import hashlib
import re
import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence
from urllib.parse import quote, urlparse

import yaml

from ..errors import ConfigError
from ..presets import Preset, load_preset, preset_from_dict
from .session import SESSION_METHODS, Calibration, check_checkpoint

#: how conditions are given to participants
ASSIGNMENTS = ("between", "within")
#: kinds of questionnaire items
QUESTION_KINDS = ("likert", "text")
#: the longest free-text answer kept (characters)
MAX_ANSWER = 2000
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
#: what a participant id (or another URL parameter's value) may be: what crowd platforms pass (letters, digits,
#: ``_``, ``-``, ``.``), never starting with ``-`` or ``.`` (a spreadsheet reads ``-1-1`` as a formula)
PARTICIPANT_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
PARAMETER_VALUE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")
#: a URL parameter's name
PARAMETER = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]{0,63}")
#: ``completion_code: per_participant``: each participant gets a code of their own
PER_PARTICIPANT = "per_participant"
FIELDS = ("name", "env", "conditions", "assignment", "episodes", "practice_episodes", "racks", "consent",
          "instructions", "questionnaire", "completion_code", "platform", "abandoned_after_minutes", "show_accuracy",
          "calibration")
PLATFORM_FIELDS = ("id_parameter", "parameters", "completion_url")


class StudyError(ConfigError):
    """A study file that cannot be run; the message names the file and the field."""


@dataclass(frozen=True)
class Condition:
    name: str
    method: str
    checkpoint: str | None  #: resolved path, or None for a method without a pretrained model
    ask_epsilon: float | None = None  #: asks where an object goes when unsure, for this error rate of its placements
    bayes_precision: float | None = None  #: blrhac_bayes: the prior precision (else the server's adapt.bayes_precision)
    allow_never_asking: bool = False  #: serve it even when its calibration expects it never to ask


@dataclass(frozen=True)
class Question:
    id: str
    text: str
    kind: str  #: likert (an integer 1..points) or text (free text, optional)
    points: int = 7
    low: str = "strongly disagree"  #: the label of 1
    high: str = "strongly agree"  #: the label of ``points``

    def check(self, answer: Any) -> Any:
        """The answer as stored, or a ``ValueError`` saying what was expected."""
        if self.kind == "likert":
            if isinstance(answer, bool) or not isinstance(answer, int) or not 1 <= answer <= self.points:
                raise ValueError(f"expected an integer from 1 to {self.points}, got {answer!r}")
            return answer
        if not isinstance(answer, str) or len(answer) > MAX_ANSWER:
            raise ValueError(f"expected a text of at most {MAX_ANSWER} characters")
        return answer

    def to_dict(self) -> dict[str, Any]:
        out = {"id": self.id, "text": self.text, "kind": self.kind}
        return out | ({"points": self.points, "low": self.low, "high": self.high} if self.kind == "likert" else {})


@dataclass(frozen=True)
class Part:
    """One stretch of a participant's plan: a session of ``episodes`` episodes (0: open-ended) with ``condition``."""

    condition: str
    episodes: int
    practice: bool


@dataclass(frozen=True)
class Platform:
    """How the study's link names its participant (a crowd platform's parameters) and where they go at the end."""

    id_parameter: str = "participant"  #: the URL parameter holding the participant id
    parameters: tuple[str, ...] = ()  #: other URL parameters stored with the participant
    completion_url: str | None = None  #: a URL template ({code}, {participant}, {<parameter>}) to send them to when done

    def completion(self, code: str | None, participant: str, parameters: Mapping[str, str] | None) -> str | None:
        """The completion URL of one participant, every value URL-encoded (absent parameters empty)."""
        if self.completion_url is None:
            return None
        values = {name: quote((parameters or {}).get(name, ""), safe="") for name in self.parameters}
        return self.completion_url.format(code=quote(code or "", safe=""), participant=quote(participant, safe=""), **values)


@dataclass(frozen=True)
class Study:
    name: str
    preset: Preset
    conditions: tuple[Condition, ...]
    assignment: str
    episodes: int  #: per condition; 0 = open-ended (the one-condition default)
    practice_episodes: int
    racks: tuple[tuple[int, ...], ...] | None  #: None = drawn from each session's seed
    consent: str
    instructions: str
    questionnaire: tuple[Question, ...]
    completion_code: str | None  #: the study's code, or :data:`PER_PARTICIPANT`
    digest: str  #: sha256 of the study file ("" for the default study)
    source: str = "default study"
    platform: Platform = Platform()
    abandoned_after_s: float | None = 3600.0  #: None: a participant never counts as abandoned
    show_accuracy: bool = True
    calibration: Calibration | None = None  #: None: the assistant's default (open-ended sessions)

    @property
    def flow(self) -> bool:
        """Whether participants go through a study's stages (a study file), or straight to open-ended sessions."""
        return bool(self.digest)

    def condition(self, name: str) -> Condition:
        return next(c for c in self.conditions if c.name == name)

    def orders(self) -> list[tuple[str, ...]]:
        """The condition orders participants are balanced over: one condition each (between), or a Williams
        design (within: every condition in every position, and every condition follows every other equally often)."""
        names = [c.name for c in self.conditions]
        if self.assignment == "between":
            return [(n,) for n in names]
        return [tuple(names[i] for i in row) for row in williams(len(names))]

    def plan(self, order: Sequence[str]) -> list[Part]:
        practice = [Part(order[0], self.practice_episodes, True)] if self.practice_episodes else []
        return practice + [Part(name, self.episodes, False) for name in order]

    def rack(self, episode: int) -> list[int] | None:
        """Episode ``episode``'s rack of a part (the list's, cycled), or None: drawn from the session's seed."""
        return None if self.racks is None else list(self.racks[episode % len(self.racks)])

    def public(self) -> dict[str, Any]:
        """What a participant's page is told (condition names stay with the researcher: blinding)."""
        return {"name": self.name, "flow": self.flow, "consent": self.consent, "instructions": self.instructions,
                "questionnaire": [q.to_dict() for q in self.questionnaire], "id_parameter": self.platform.id_parameter,
                "parameters": list(self.platform.parameters), "show_accuracy": self.show_accuracy}

    def condition_calibration(self) -> Calibration | None:
        """How an asking condition's threshold is calibrated at start: on the sessions this study serves (its
        ``episodes`` per condition, each from a fresh agent, none left out), with the study's person model."""
        if not self.flow:
            return None
        return self.calibration or Calibration(episodes=self.episodes, warmup_episodes=0)

    @classmethod
    def single(cls, preset: Preset, method: str, checkpoint: str | None, ask_epsilon: float | None = None) -> "Study":
        """Today's ``serve.py env=... checkpoint=...``: one condition named after the method, open-ended."""
        return cls("default", preset, (Condition(method, method, checkpoint, ask_epsilon),), "between", 0, 0, None, "",
                   "", (), None, "")


def williams(n: int) -> list[list[int]]:
    """A Williams design for ``n`` conditions: n orders (2n when n is odd, the square and its mirror)."""
    first = [0]
    low, high = 1, n - 1
    for k in range(1, n):
        if k % 2:
            first.append(low)
            low += 1
        else:
            first.append(high)
            high -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    return rows + [row[::-1] for row in rows] if n % 2 else rows


def _text(raw: Mapping, key: str, where: str, default: str = "") -> str:
    value = raw.get(key, default)
    if not isinstance(value, str):
        raise StudyError(f"{where}: {key}: expected a text, got {value!r}")
    return value.strip()


def _int(raw: Mapping, key: str, where: str, default: int, low: int) -> int:
    value = raw.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise StudyError(f"{where}: {key}: expected an integer >= {low}, got {value!r}")
    return value


def _condition(raw: Any, k: int, base: Path, where: str) -> Condition:
    at = f"{where}: conditions[{k}]"
    if not isinstance(raw, Mapping):
        raise StudyError(f"{at}: expected a mapping with name and method, got {raw!r}")
    known = ("name", "method", "checkpoint", "ask_epsilon", "bayes_precision", "allow_never_asking")
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise StudyError(f"{at}: unknown field(s) {unknown}; expected {', '.join(known)}")
    name = raw.get("name")
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise StudyError(f"{at}: name: expected 1 to 64 letters, digits, '_', '.' or '-', got {name!r}")
    method = raw.get("method")
    if method not in SESSION_METHODS:
        raise StudyError(f"{at}: method: expected one of {list(SESSION_METHODS)}, got {method!r}")
    checkpoint = raw.get("checkpoint")
    if checkpoint is not None:
        if not isinstance(checkpoint, str) or not checkpoint:
            raise StudyError(f"{at}: checkpoint: expected a path, got {checkpoint!r}")
        path = Path(checkpoint) if Path(checkpoint).is_absolute() else base / checkpoint
        if not path.is_file():
            raise StudyError(f"{at}: checkpoint: {path} does not exist")
        checkpoint = str(path)
    try:
        check_checkpoint(method, checkpoint)
    except ConfigError as err:
        raise StudyError(f"{at}: {err}") from None
    numbers = {}
    for key, high in (("ask_epsilon", 1), ("bayes_precision", None)):
        value = raw.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0
                                  or (high is not None and value >= high)):
            raise StudyError(f"{at}: {key}: expected a number in (0, {high or 'inf'}), got {value!r}")
        numbers[key] = None if value is None else float(value)
    allow = raw.get("allow_never_asking", False)
    if not isinstance(allow, bool):
        raise StudyError(f"{at}: allow_never_asking: expected true or false, got {allow!r}")
    if allow and numbers["ask_epsilon"] is None:
        raise StudyError(f"{at}: allow_never_asking: only for a condition that asks (with ask_epsilon)")
    return Condition(name, method, checkpoint, **numbers, allow_never_asking=allow)


def _question(raw: Any, k: int, where: str) -> Question:
    at = f"{where}: questionnaire[{k}]"
    if not isinstance(raw, Mapping):
        raise StudyError(f"{at}: expected a mapping with id, text and kind, got {raw!r}")
    unknown = sorted(set(raw) - {"id", "text", "kind", "points", "low", "high"})
    if unknown:
        raise StudyError(f"{at}: unknown field(s) {unknown}; expected id, text, kind, points, low, high")
    qid = raw.get("id")
    if not isinstance(qid, str) or not NAME.fullmatch(qid):
        raise StudyError(f"{at}: id: expected 1 to 64 letters, digits, '_', '.' or '-', got {qid!r}")
    kind = raw.get("kind", "likert")
    if kind not in QUESTION_KINDS:
        raise StudyError(f"{at}: kind: expected one of {list(QUESTION_KINDS)}, got {kind!r}")
    text = _text(raw, "text", at)
    if not text:
        raise StudyError(f"{at}: text: expected the question's text")
    points = _int(raw, "points", at, 7, 2)
    if points > 11:
        raise StudyError(f"{at}: points: expected at most 11, got {points}")
    return Question(qid, text, kind, points, _text(raw, "low", at, "strongly disagree"),
                    _text(raw, "high", at, "strongly agree"))


def load_study(path: str | Path) -> Study:
    """The study file at ``path``, validated whole: every error names the file and the field, before any work."""
    path = Path(path)
    where = f"study file {str(path)!r}"
    if not path.is_file():
        raise StudyError(f"study: {path} does not exist")
    data = path.read_bytes()
    try:
        raw = yaml.safe_load(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise StudyError(f"{where}: expected a UTF-8 YAML text file") from None
    except yaml.YAMLError as err:
        raise StudyError(f"{where} is not valid YAML: {err}") from None
    if not isinstance(raw, Mapping):
        raise StudyError(f"{where}: expected a mapping of study fields, got {type(raw).__name__}")
    unknown = sorted(set(raw) - set(FIELDS))
    if unknown:
        raise StudyError(f"{where}: unknown field(s) {unknown}; expected some of {list(FIELDS)}")
    for key in ("name", "env", "conditions"):
        if key not in raw:
            raise StudyError(f"{where}: missing required field {key!r}")
    name = raw["name"]
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise StudyError(f"{where}: name: expected 1 to 64 letters, digits, '_', '.' or '-', got {name!r}")
    base = path.parent
    env = raw["env"]
    if not isinstance(env, str) or not env:
        raise StudyError(f"{where}: env: expected a preset name or YAML path, got {env!r}")
    local = base / env
    try:
        preset = load_preset(local if env.endswith((".yaml", ".yml")) and local.is_file() else env)
    except ConfigError as err:
        raise StudyError(f"{where}: env: {err}") from None
    conditions = raw["conditions"]
    if not isinstance(conditions, list) or not conditions:
        raise StudyError(f"{where}: conditions: expected a list of at least one condition")
    conditions = tuple(_condition(c, k, base, where) for k, c in enumerate(conditions))
    names = [c.name for c in conditions]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise StudyError(f"{where}: conditions: names must differ, got {repeated} more than once")
    assignment = raw.get("assignment", "between")
    if assignment not in ASSIGNMENTS:
        raise StudyError(f"{where}: assignment: expected one of {list(ASSIGNMENTS)}, got {assignment!r}")
    episodes = _int(raw, "episodes", where, 5, 1)
    practice = _int(raw, "practice_episodes", where, 0, 0)
    racks = _racks(raw.get("racks", "drawn"), preset, where)
    questions = raw.get("questionnaire") or []
    if not isinstance(questions, list):
        raise StudyError(f"{where}: questionnaire: expected a list of items, got {questions!r}")
    questionnaire = tuple(_question(q, k, where) for k, q in enumerate(questions))
    ids = [q.id for q in questionnaire]
    if len(set(ids)) != len(ids):
        raise StudyError(f"{where}: questionnaire: item ids must differ, got {ids}")
    code = raw.get("completion_code")
    if code is not None and (not isinstance(code, (str, int)) or isinstance(code, bool) or not str(code).strip()):
        raise StudyError(f"{where}: completion_code: expected a text, or {PER_PARTICIPANT} (a code per participant), got {code!r}")
    platform = _platform(raw.get("platform"), where)
    if platform.completion_url is not None and code is None:
        raise StudyError(f"{where}: platform: completion_url: needs a completion_code (the study's, or {PER_PARTICIPANT})")
    minutes = raw.get("abandoned_after_minutes", 60)
    if minutes is not None and (isinstance(minutes, bool) or not isinstance(minutes, (int, float)) or not minutes > 0):
        raise StudyError(f"{where}: abandoned_after_minutes: expected a number of minutes > 0, or null (never), got {minutes!r}")
    show = raw.get("show_accuracy", True)
    if not isinstance(show, bool):
        raise StudyError(f"{where}: show_accuracy: expected true or false, got {show!r}")
    return Study(name, preset, conditions, assignment, episodes, practice, racks, _text(raw, "consent", where),
                 _text(raw, "instructions", where), questionnaire, None if code is None else str(code).strip(),
                 hashlib.sha256(data).hexdigest(), where, platform, None if minutes is None else 60.0 * minutes, show,
                 _calibration(raw.get("calibration"), preset, episodes, where))


def _platform(raw: Any, where: str) -> Platform:
    at = f"{where}: platform"
    if raw is None:
        return Platform()
    if not isinstance(raw, Mapping):
        raise StudyError(f"{at}: expected a mapping of {', '.join(PLATFORM_FIELDS)}, got {raw!r}")
    unknown = sorted(set(raw) - set(PLATFORM_FIELDS))
    if unknown:
        raise StudyError(f"{at}: unknown field(s) {unknown}; expected some of {list(PLATFORM_FIELDS)}")
    id_parameter = raw.get("id_parameter", "participant")
    if not isinstance(id_parameter, str) or not PARAMETER.fullmatch(id_parameter):
        raise StudyError(f"{at}: id_parameter: expected a URL parameter's name (letters, digits, '_', '.', '-'), got {id_parameter!r}")
    parameters = raw.get("parameters") or []
    if not isinstance(parameters, list) or not all(isinstance(p, str) and PARAMETER.fullmatch(p) for p in parameters):
        raise StudyError(f"{at}: parameters: expected a list of URL parameter names, got {parameters!r}")
    if len(set(parameters)) != len(parameters) or id_parameter in parameters:
        raise StudyError(f"{at}: parameters: expected distinct names other than id_parameter {id_parameter!r}, got {parameters}")
    url = raw.get("completion_url")
    if url is not None:
        allowed = {"code", "participant", *parameters}
        try:
            names = [field for _, field, _, _ in string.Formatter().parse(url) if field is not None] if isinstance(url, str) else None
        except ValueError as err:
            raise StudyError(f"{at}: completion_url: not a URL template ({err})") from None
        parsed = urlparse(url) if isinstance(url, str) else None
        if parsed is None or parsed.scheme not in ("http", "https") or not parsed.netloc or names is None:
            raise StudyError(f"{at}: completion_url: expected an http(s) URL (with {{code}} where the code goes), got {url!r}")
        wrong = sorted(set(names) - allowed)
        if wrong:
            raise StudyError(f"{at}: completion_url: unknown placeholder(s) {wrong}; expected some of {sorted(allowed)}")
    return Platform(id_parameter, tuple(parameters), url)


def _calibration(raw: Any, preset: Preset, episodes: int, where: str) -> Calibration | None:
    """The study's ``calibration``: ``person`` (the simulated people's person model, default the preset's) and
    ``people`` (how many, default 25), over the study's own ``episodes`` per session."""
    at = f"{where}: calibration"
    if raw is None:
        return None
    if not isinstance(raw, Mapping) or set(raw) - {"person", "people"}:
        raise StudyError(f"{at}: expected a mapping of person ({{pick, temperature}}) and people, got {raw!r}")
    person = None
    if raw.get("person") is not None:
        try:
            person = preset_from_dict({**preset.to_dict(), "person": raw["person"]}, source=at).person
        except ConfigError as err:
            raise StudyError(str(err)) from None
    people = _int(raw, "people", at, 25, 1)
    return Calibration(episodes=episodes, warmup_episodes=0, people=people, person=person)


def _racks(value: Any, preset: Preset, where: str) -> tuple[tuple[int, ...], ...] | None:
    if value == "drawn":
        return None
    if not isinstance(value, list) or not value:
        raise StudyError(f"{where}: racks: expected drawn or a list of racks (lists of object types)")
    names = list(preset.object_names or [])
    racks = []
    for k, rack in enumerate(value):
        if not isinstance(rack, list) or len(rack) != preset.horizon:
            raise StudyError(f"{where}: racks[{k}]: expected {preset.horizon} objects (the preset's episode), got {rack!r}")
        types = []
        for item in rack:
            if isinstance(item, str) and item in names:
                types.append(names.index(item))
            elif isinstance(item, int) and not isinstance(item, bool) and 0 <= item < preset.num_objects:
                types.append(item)
            else:
                raise StudyError(f"{where}: racks[{k}]: {item!r} is no object of {preset.name!r} "
                                 f"(expected a type 0..{preset.num_objects - 1}{' or one of ' + str(names) if names else ''})")
        if not preset.replacement and len(set(types)) != len(types):
            raise StudyError(f"{where}: racks[{k}]: {preset.name!r} draws without replacement; an object appears twice")
        racks.append(tuple(types))
    return tuple(racks)
