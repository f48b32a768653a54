# Visual localization service for an onboard computer.
#
# The steps below are the same as the README's quick start and .ci/run: install the project
# with pip from pyproject.toml (versions pinned by constraints.txt), build the embedded default
# map with `python -m app map default`, serve with `python -m app serve`. Keep them identical
# when either changes.
#
# Two stages: everything is installed and built in the first; the image is then one copy of its
# file system without what a running service never reads (package caches, manuals,
# translations), which deleting in a later layer of the same image would not free.
FROM python:3.11-slim AS build

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/home/vpr/.cache/numba

RUN useradd --create-home --uid 1000 vpr
WORKDIR /srv/vpr

# Dependencies first, in their own layer: it stays cached while only the code changes.
# The exact versions come from constraints.txt, so a rebuild later installs the same code.
# No bytecode is compiled here (about 110 MB for every module of every package); the modules
# the service really imports get theirs in the map step below. Not needed to run the packages:
# their test suites, sources and headers of their C extensions, type stubs, OpenCV's cascade
# classifiers.
COPY pyproject.toml constraints.txt ./
RUN python -c "import tomllib; deps = tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']; open('/tmp/requirements.txt', 'w').write('\n'.join(deps))" \
    && pip install --no-compile -c constraints.txt -r /tmp/requirements.txt \
    && pip check \
    && site=$(python -c "import sysconfig; print(sysconfig.get_path('purelib'))") \
    && for pkg in numpy scipy numba llvmlite; do \
         find "$site/$pkg" -depth -type d -name tests -exec rm -rf {} +; \
       done \
    && find "$site" -type f \( -name '*.pyi' -o -name '*.pxd' -o -name '*.pyx' -o -name '*.c' \
         -o -name '*.h' -o -name '*.hpp' -o -name '*.cpp' \) -delete \
    && rm -f "$site"/cv2/data/*.xml /tmp/requirements.txt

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
    && chown -R vpr:vpr /srv/vpr/index /home/vpr/.cache \
    && rm -rf /var/cache/apt/* /var/lib/apt/lists/* /usr/share/doc/* /usr/share/man/* \
         /usr/share/info/* /usr/share/locale/* /root/.cache

FROM scratch
COPY --from=build / /
ENV PATH=/usr/local/bin:/usr/local/sbin:/usr/sbin:/usr/bin:/sbin:/bin \
    LANG=C.UTF-8 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/home/vpr/.cache/numba \
    VPR_HOST=0.0.0.0 \
    VPR_PORT=8000
WORKDIR /srv/vpr
USER vpr
EXPOSE 8000
# Healthy means ready to localize: /ready answers 503 while the map loads or when it failed.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import os, urllib.request as u; u.urlopen('http://127.0.0.1:' + os.environ.get('VPR_PORT', '8000') + '/ready', timeout=4)" || exit 1

# The address comes from VPR_HOST and VPR_PORT (app/settings.py).
CMD ["python", "-m", "app", "serve"]
