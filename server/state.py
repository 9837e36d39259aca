"""The application's typed state: one ``web.AppKey`` per shared object.

``create_app`` (server/app.py) fills them; the handlers in ``assets.py`` and ``scenes.py``
read them. They live apart from the app so that the handlers import them at the top, with
no import cycle through ``app.py``.
"""

from __future__ import annotations

from aiohttp import web

from nerfhub.server.coding import CodedMemo
from nerfhub.server.metrics import Metrics
from nerfhub.server.origin import Source
from nerfhub.server.settings import Settings

SETTINGS = web.AppKey("settings", Settings)
SOURCE = web.AppKey("source", Source)
METRICS = web.AppKey("metrics", Metrics)
TOKEN = web.AppKey("admin_token", str)
STARTED = web.AppKey("started", float)
RATE = web.AppKey("lut_rate", dict)
CODED = web.AppKey("coded_blobs", CodedMemo)
