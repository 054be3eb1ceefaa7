"""Vision services: the detector behind a network interface.

:mod:`skelgrasp.service.http` is ``skelgrasp serve --http`` (``pip install
'skelgrasp[serve]'``); :mod:`skelgrasp.service.bench` is ``skelgrasp bench serve``.
Nothing here is imported by the core.
"""

__all__: list[str] = []
