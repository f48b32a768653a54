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
# No bytecode is compiled here (about 110 MB for every module of every package); the modules
# the service really imports get theirs in the map step below. The packages' own test suites
# are not needed to run them.
COPY pyproject.toml constraints.txt ./
RUN python -c "import tomllib; deps = tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']; open('/tmp/requirements.txt', 'w').write('\n'.join(deps))" \
    && pip install --no-compile -c constraints.txt -r /tmp/requirements.txt \
    && pip check \
    && site=$(python -c "import sysconfig; print(sysconfig.get_path('purelib'))") \
    && for pkg in numpy scipy numba llvmlite matplotlib mpl_toolkits; do \
         find "$site/$pkg" -depth -type d -name tests -exec rm -rf {} +; \
       done \
    && rm /tmp/requirements.txt

COPY README.md ./
COPY app ./app
COPY index ./index
# PIP_CONSTRAINT also reaches the isolated environment that builds the editable wheel.
RUN PIP_CONSTRAINT=/srv/vpr/constraints.txt pip install --no-deps -e .

# Render the default scene and build its map now, so the container serves at once; then
# `python -m app warm` starts the service once and localizes a map photo: every kernel a query
# needs is in the numba cache and the modules a start and a request import have their
# bytecode, so the first request after /ready is as fast as the others. The service user owns
# only what it writes: the maps and the kernel cache.
RUN python -m app map default \
    && PYTHONDONTWRITEBYTECODE= python -m app warm \
    && chown -R vpr:vpr /srv/vpr/index /home/vpr/.cache

USER vpr
EXPOSE 8000
# Healthy means ready to localize: /ready answers 503 while the map loads or when it failed.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import os, urllib.request as u; u.urlopen('http://127.0.0.1:' + os.environ.get('VPR_PORT', '8000') + '/ready', timeout=4)" || exit 1

# The address comes from VPR_HOST and VPR_PORT (app/settings.py).
CMD ["python", "-m", "app", "serve"]
