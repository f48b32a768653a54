# Visual localization service for an onboard computer.
#
# The steps below are the same as the README's quick start and .ci/run: install the project
# with pip from pyproject.toml (versions pinned by constraints.txt), build the embedded default
# map with `python -m app map default`, serve with `python -m app serve`. Keep them identical
# when either changes.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/home/vpr/.cache/numba \
    VPR_HOST=0.0.0.0 \
    VPR_PORT=8000

RUN useradd --create-home --uid 1000 vpr
WORKDIR /srv/vpr

# Dependencies first, in their own layer: it stays cached while only the code changes.
# The exact versions come from constraints.txt, so a rebuild later installs the same code.
COPY pyproject.toml constraints.txt ./
RUN python -c "import tomllib; deps = tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']; open('/tmp/requirements.txt', 'w').write('\n'.join(deps))" \
    && pip install -c constraints.txt -r /tmp/requirements.txt

COPY README.md ./
COPY app ./app
COPY index ./index
# PIP_CONSTRAINT also reaches the isolated environment that builds the editable wheel.
RUN PIP_CONSTRAINT=/srv/vpr/constraints.txt pip install --no-deps -e . && chown -R vpr:vpr /srv/vpr

USER vpr
# Render the default scene and build its map now, so the container serves at once.
RUN python -m app map default

EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=4)" || exit 1

CMD ["python", "-m", "app", "serve", "--host", "0.0.0.0", "--port", "8000"]
