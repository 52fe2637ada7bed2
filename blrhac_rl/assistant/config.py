"""Typed configs of the assistant's recipes (serve, simulate_clients, export_sessions), validated in
``__post_init__``; ``blrhac_rl/config.py`` registers them with hydra."""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import ipaddress
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlparse

from .. import checks
from ..agents.methods import AgentParams
from ..errors import ConfigError
from ..locks import check_out_dir, hold_out_dir, hold_path
from ..presets import load_preset
from .session import SESSION_METHODS, check_checkpoint
from .store import SYNC_MODES
from .study import Study, load_study


#: the environment variable the researcher password may come from
PASSWORD_ENV = "BLRHAC_PASSWORD"
#: names of this machine's loopback interface, all served when the server binds one of them
LOOPBACK = {"127.0.0.1", "localhost", "[::1]"}


class ResearcherPassword:
    """The researcher password, kept only as a salted scrypt hash in memory (never written anywhere)."""

    def __init__(self, password: str, source: str):
        if len(password) < 8:
            raise ConfigError(f"{source}: expected a password of at least 8 characters")
        self._salt = os.urandom(16)
        self._hash = self._digest(password)

    def _digest(self, password: str) -> bytes:
        return hashlib.scrypt(password.encode(), salt=self._salt, n=2**14, r=8, p=1)

    def matches(self, password: str) -> bool:
        return hmac.compare_digest(self._digest(password), self._hash)

    @classmethod
    def load(cls, password_file: str | None) -> "ResearcherPassword | None":
        """From ``password_file`` (its first line) when given, else from :data:`PASSWORD_ENV`, else None."""
        if password_file is not None:
            path = Path(password_file)
            if not path.is_file():
                raise ConfigError(f"password_file: {password_file} does not exist")
            try:
                lines = path.read_text(encoding="utf-8").splitlines()
            except (OSError, UnicodeDecodeError) as err:
                raise ConfigError(f"password_file: cannot read {password_file} as text ({err})") from None
            return cls(lines[0] if lines else "", f"password_file {password_file}")
        value = os.environ.get(PASSWORD_ENV)
        return None if value is None else cls(value, PASSWORD_ENV)


@dataclass
class ServeConfig:
    """recipes/serve.py: the web app of one preset and model, recording into one SQLite database."""

    study: str | None = None  #: a study file (conditions, assignment, texts, questionnaire: assistant.study); it names the env, methods and checkpoints
    env: str = "kitchen"  #: preset name or YAML path (without a study file)
    checkpoint: str | None = None  #: the transformer/prior best.pt (method blrhac; without a study file); read here, never from a client
    method: str = "blrhac"  #: blrhac (the paper's warm_start schedule), linear or blrhac_bayes (adapt.bayes_precision; without a study file)
    ask_epsilon: float | None = None  #: the agent asks where an object goes when unsure, calibrated at start for this error rate of its placements (without a study file; a study's condition has its own)
    allow_never_asking: bool = False  #: serve an ask_epsilon whose calibration expects it never to ask (refused otherwise; a study's condition has its own)
    db: str = "sessions.sqlite"  #: the SQLite database (WAL) every session and step is written to
    host: str = "127.0.0.1"  #: interface to bind; 127.0.0.1 keeps the app on this machine
    port: int = 8000  #: TCP port
    password: str | None = None  #: refused: a password here shows in ps and the shell history (use BLRHAC_PASSWORD or password_file)
    password_file: str | None = None  #: a file holding the researcher password (its first line); else BLRHAC_PASSWORD; neither = researcher routes disabled (404)
    seed: int = 0  #: seeds the sessions' tie-breaking streams and drawn racks
    sync: str = "normal"  #: SQLite synchronous: normal (survives a killed server) or full (an fsync per step)
    max_body_bytes: int = 16384  #: larger request bodies are refused (413)
    max_json_depth: int = 8  #: JSON bodies nested deeper are refused (400) before they are parsed
    allowed_hosts: list[str] = field(default_factory=list)  #: Host headers accepted besides the served host:port (and localhost's names when bound to loopback)
    allowed_origins: list[str] = field(default_factory=list)  #: Origin headers accepted besides the served origins (http://<allowed host>)
    max_sessions: int = 10000  #: sessions the database may hold; creating more is refused (429)
    session_rate: int = 30  #: new sessions one client address may create per minute (429 beyond)
    login_rate: int = 10  #: wrong researcher passwords one client address (or one browser the researcher logged in from) may try per minute (429 beyond)
    trusted_proxies: list[str] = field(default_factory=list)  #: addresses or networks of the reverse proxy in front (e.g. [127.0.0.1]): only its X-Forwarded-For / -Proto are believed; none by default, so no client can pick its own address
    idle_timeout_s: int = 30  #: a keep-alive connection with no request for this long is closed (uvicorn's timeout_keep_alive)
    header_timeout_s: float = 10.0  #: a connection whose request headers have not all arrived this long after it opened (or after its first byte) is closed
    body_timeout_s: float = 10.0  #: a request body not all arrived this long after the headers: 408, the connection closed
    max_header_bytes: int = 16384  #: request line and headers longer than this are refused (h11's incomplete-event limit, 400)
    device: str = "cpu"  #: where psi runs
    log_level: str = "warning"  #: uvicorn's log level
    adapt: AgentParams = field(default_factory=AgentParams)  #: the online rule and learning rate

    def __post_init__(self):
        if self.study is not None:
            if self.checkpoint is not None or self.method != "blrhac" or self.env != "kitchen" or self.ask_epsilon is not None:
                raise ConfigError("study: the study file names the env, the methods and the checkpoints; leave env=, "
                                  "method=, checkpoint= and ask_epsilon= out")
            self.served_study: Study = load_study(self.study)
            self.preset = self.served_study.preset
        else:
            self.preset = load_preset(self.env)
            checks.choice(self.method, "method", SESSION_METHODS)
            check_checkpoint(self.method, self.checkpoint)
            if self.checkpoint is not None and not Path(self.checkpoint).is_file():
                raise ConfigError(f"checkpoint: {self.checkpoint} does not exist")
            if self.ask_epsilon is not None:
                checks.number(self.ask_epsilon, "ask_epsilon", low=0, strict=True, high=1)
            self.served_study = Study.single(self.preset, self.method, self.checkpoint, self.ask_epsilon)
        if not self.db or Path(self.db).is_dir():
            raise ConfigError(f"db: expected a database file path, got {self.db!r}")
        if not isinstance(self.host, str) or not self.host:
            raise ConfigError(f"host: expected an interface address, got {self.host!r}")
        if not isinstance(self.port, int) or isinstance(self.port, bool) or not 0 <= self.port <= 65535:
            raise ConfigError(f"port: expected an integer in [0, 65535], got {self.port!r}")
        if self.password is not None:
            raise ConfigError(
                "password: not on the command line (it would show in ps and the shell history); set the environment "
                f"variable {PASSWORD_ENV} or password_file=PATH instead"
            )
        self.researcher = ResearcherPassword.load(self.password_file)
        for name in ("max_json_depth", "max_sessions", "session_rate", "login_rate", "idle_timeout_s"):
            checks.positive_int(getattr(self, name), name)
        for name in ("header_timeout_s", "body_timeout_s"):
            checks.number(getattr(self, name), name, low=0, strict=True)
        checks.integer(self.max_header_bytes, "max_header_bytes", low=1024)
        if not isinstance(self.allow_never_asking, bool):
            raise ConfigError(f"allow_never_asking: expected true or false, got {self.allow_never_asking!r}")
        self.trusted_proxies = [_check_proxy(p) for p in self.trusted_proxies]
        for name in ("allowed_hosts", "allowed_origins"):
            values = getattr(self, name)
            if not all(isinstance(v, str) and v and v == v.strip() for v in values):
                raise ConfigError(f"{name}: expected a list of non-empty names, got {values!r}")
        checks.integer(self.seed, "seed", low=0)
        checks.choice(self.sync, "sync", SYNC_MODES)
        checks.integer(self.max_body_bytes, "max_body_bytes", low=256)
        checks.choice(self.log_level, "log_level", ("critical", "error", "warning", "info", "debug"))
        if self.adapt.warm_start_init != "last":
            raise ConfigError("adapt.warm_start_init: the assistant runs warm_start with last; expected last")

    @property
    def out_dir(self) -> str:
        return self.db

    @property
    def hosts(self) -> set[str]:
        """The Host headers the server answers (DNS rebinding: any other name is refused)."""
        names = {self.host}
        if self.host in LOOPBACK:
            names |= LOOPBACK
        served = {f"{name}:{self.port}" for name in names} | (names if self.port == 80 else set())
        return served | {h.lower() for h in self.allowed_hosts}

    @property
    def origins(self) -> set[str]:
        """The Origin headers a request may carry (a page of another site may not drive the API)."""
        return {f"http://{h}" for h in self.hosts} | {f"https://{h}" for h in self.hosts} | set(self.allowed_origins)

    def lock(self):
        """One server per database: the lock file beside it."""
        return hold_path(self.db, "db")


def _check_proxy(value) -> str:
    """A trusted proxy: an IP address or network (never ``*``: that would trust every client's header)."""
    try:
        return str(ipaddress.ip_network(value, strict=False)) if "/" in str(value) else str(ipaddress.ip_address(value))
    except ValueError:
        raise ConfigError(f"trusted_proxies: expected IP addresses or networks of the reverse proxy (e.g. 127.0.0.1 "
                          f"or 10.0.0.0/8), got {value!r}") from None


def _check_url(url: str) -> str:
    parsed = urlparse(url) if isinstance(url, str) else None
    if parsed is None or parsed.scheme not in ("http", "https") or not parsed.netloc:
        raise ConfigError(f"url: expected http://host:port of a running serve.py, got {url!r}")
    return url.rstrip("/")


@dataclass
class SimulateConfig:
    """recipes/simulate_clients.py: simulated people of a preset's split, playing the server over HTTP at once,
    episode by episode as the in-process adaptation protocol plays them (same seed, same people)."""

    url: str = "http://127.0.0.1:8000"  #: the server
    env: str = "kitchen"  #: the server's preset (its name or YAML path)
    people: int = 50  #: simulated people, the first of the split
    episodes: int = 20  #: scored episodes per person
    warmup_episodes: int = 1  #: unscored episodes first, as the protocol's warm-up
    split: str = "test"  #: the population split people come from
    seed: int = 0  #: the protocol's seed (population, env draws)
    concurrency: int = 50  #: requests in flight at most
    rate: float | None = None  #: clicks (step requests; N + 1 per episode of N objects) per second all people offer together, with seeded think times; None = no think time
    timeout_s: float = 30.0  #: per request
    out_dir: str | None = None  #: when set: writes simulate_clients.json (accuracy per episode) there

    def __post_init__(self):
        self.url = _check_url(self.url)
        self.preset = load_preset(self.env)
        checks.positive_int(self.people, "people")
        checks.positive_int(self.episodes, "episodes")
        checks.integer(self.warmup_episodes, "warmup_episodes", low=0)
        size = self.preset.population.split_size(self.split)
        if self.people > size:
            raise ConfigError(f"people: the {self.split} split of {self.preset.name!r} has {size} people, asked for {self.people}")
        checks.integer(self.seed, "seed", low=0)
        checks.positive_int(self.concurrency, "concurrency")
        if self.rate is not None:
            checks.number(self.rate, "rate", low=0, strict=True)
        checks.number(self.timeout_s, "timeout_s", low=0, strict=True)
        if self.out_dir is not None:
            check_out_dir(self.out_dir)

    def lock(self):
        return hold_out_dir(self.out_dir) if self.out_dir is not None else contextlib.nullcontext()


@dataclass
class ExportConfig:
    """recipes/export_sessions.py: recorded sessions as a dataset in generate.py's format, for pretrain.py."""

    db: str = "sessions.sqlite"  #: the server's SQLite database (read only)
    out_dir: str = "results/sessions-data"  #: the dataset directory (written atomically; never overwritten)
    episodes_per_person: int = 1  #: E: each person's finished episodes in blocks of E (history windows cross episodes within a block); leftovers are dropped
    eval_share: float = 0.2  #: share of the people (at least one) whose blocks form the eval split (test and test_far hold the same)
    seed: int = 0  #: seeds the people's assignment to splits
    condition: str | None = None  #: only the sessions of this study condition (None: every condition); practice sessions are always left out
    mix_dir: str | None = None  #: a generated dataset of the same preset to mix into the train split
    mix_weight: float = 0.0  #: share of the train split's transitions that come from mix_dir (0 <= w < 1)

    def __post_init__(self):
        if not Path(self.db).is_file():
            raise ConfigError(f"db: {self.db} does not exist")
        check_out_dir(self.out_dir)
        checks.positive_int(self.episodes_per_person, "episodes_per_person")
        checks.number(self.eval_share, "eval_share", low=0, strict=True, high=1)
        checks.integer(self.seed, "seed", low=0)
        checks.number(self.mix_weight, "mix_weight", low=0, high=1)
        if self.condition is not None and (not isinstance(self.condition, str) or not self.condition):
            raise ConfigError(f"condition: expected a condition's name, got {self.condition!r}")
        if (self.mix_dir is None) != (self.mix_weight == 0):
            raise ConfigError("mix_weight: give mix_dir and a mix_weight in (0, 1) together, or neither")
        if self.mix_dir is not None and not Path(self.mix_dir).is_dir():
            raise ConfigError(f"mix_dir: {self.mix_dir} is not a dataset directory")
        if not math.isfinite(self.mix_weight):
            raise ConfigError("mix_weight: expected a finite number")

    def lock(self):
        return hold_out_dir(self.out_dir)

