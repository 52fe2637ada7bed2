"""The live assistant: a person works with the adapting agent in a browser; every step goes to SQLite.

    python recipes/serve.py env=kitchen checkpoint=PATH/best.pt db=sessions.sqlite host=127.0.0.1 port=8000
    BLRHAC_PASSWORD=... python recipes/serve.py env=kitchen checkpoint=PATH/best.pt  # + /researcher and the CSV
    python recipes/serve.py env=kitchen checkpoint=PATH/best.pt password_file=PATH  # the same, the password from a file
    python recipes/serve.py env=kitchen method=linear                                # no checkpoint needed
    python recipes/serve.py study=studies/kitchen-pilot.yaml db=kitchen-pilot.sqlite  # a study: its conditions, flow, texts
    python recipes/serve.py study=... "trusted_proxies=[127.0.0.1]" "allowed_hosts=[study.example.org]"  # behind a proxy

Binds 127.0.0.1 unless ``host=`` says otherwise. Needs the serve extra: ``pip install -e ".[serve]"``.
uvicorn's proxy settings are set here, never left to its defaults (which believe ``X-Forwarded-For`` from
127.0.0.1, or whatever ``FORWARDED_ALLOW_IPS`` says): ``X-Forwarded-For`` and ``X-Forwarded-Proto`` are read
only from ``trusted_proxies`` (none by default), so a client cannot choose the address its rate limits count.
SIGTERM and SIGINT both stop it cleanly: the answered requests finish, the database is closed (its WAL folded
back) and the lock beside it removed.
"""

import signal
import sys

import hydra
import uvicorn

from blrhac_rl.assistant.app import make_app
from blrhac_rl.assistant.protocol import h11_protocol
from blrhac_rl.config import ServeRecipe, recipe, register_configs

register_configs("serve")


@hydra.main(config_path=None, config_name="serve", version_base="1.3")
@recipe
def main(config: ServeRecipe) -> None:
    app = make_app(config)
    recorder, study = app.state.recorder, config.served_study
    served = (f"study {study.name!r}: {', '.join(c.name for c in study.conditions)}, {len(recorder.participants)} "
              f"participants" if study.flow else f"{config.method}, {len(recorder.rows)} recorded sessions")
    print(f"serving {config.preset.name} ({served} in {config.db}) on "
          f"http://{config.host}:{config.port}/" + (" (researcher page at /researcher)" if config.researcher else ""),
          flush=True)
    for condition in study.conditions:
        asking = recorder.assistants[condition.name].asking
        if asking is not None:
            print(f"condition {condition.name} asks when unsure: {asking.describe(study.preset)}", flush=True)
    proxies = config.trusted_proxies
    print(f"behind the trusted proxies {', '.join(proxies)}: their X-Forwarded-For and X-Forwarded-Proto are believed"
          if proxies else "no trusted proxy: X-Forwarded-For and X-Forwarded-Proto are ignored (trusted_proxies=[...] names one)",
          flush=True)
    # uvicorn shuts down gracefully on SIGTERM, then raises it again: as an exit, not a kill, so the lock is released
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))
    uvicorn.run(app, host=config.host, port=config.port, log_level=config.log_level, access_log=False,
                proxy_headers=bool(proxies), forwarded_allow_ips=list(proxies),
                timeout_keep_alive=config.idle_timeout_s, h11_max_incomplete_event_size=config.max_header_bytes,
                http=h11_protocol(config.header_timeout_s))


if __name__ == "__main__":
    main()
