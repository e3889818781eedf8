"""``python -m services.healthcheck [URL]``: exit 0 when URL answers 200 (container HEALTHCHECK;
slim images have no curl).  Without a URL: the service's own (``FAVOR_SERVICE``, see
:func:`services.__main__.health_url`)."""

from __future__ import annotations

import os
import sys
import urllib.request


def main() -> int:
    if len(sys.argv) > 1:
        url = sys.argv[1]
    else:
        from services.__main__ import health_url, service_name

        url = health_url(service_name(os.environ), os.environ)
    try:
        with urllib.request.urlopen(url, timeout=3) as resp:
            return 0 if resp.status == 200 else 1
    except OSError:
        return 1


if __name__ == "__main__":
    sys.exit(main())
