# feedd with the simulated arm, for a caregiver's machine:
#   docker build -t feedd .
#   docker run -p 8000:8000 -v feedd-data:/data -e FEEDD_API__OPERATOR_TOKENS='["<a long secret>"]' feedd
# The container listens on all its interfaces, so without tokens it refuses to start and says why.
# tests/test_api_dockerfile.py runs this file's install and start steps in a plain virtual environment.
FROM python:3.11-slim-bookworm

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1

RUN useradd --system --create-home --uid 10001 --user-group feedd \
    && mkdir -p /data \
    && chown feedd:feedd /data

WORKDIR /opt/feedd/src
COPY pyproject.toml README.md ./
COPY config ./config
COPY feedd ./feedd
COPY api ./api
COPY sim ./sim
RUN python -m venv /opt/feedd/venv && /opt/feedd/venv/bin/pip install .

ENV PATH=/opt/feedd/venv/bin:$PATH \
    FEEDD_CONFIG=/opt/feedd/src/config/default.toml \
    FEEDD_STORE__DATA_DIR=/data \
    FEEDD_API__HOST=0.0.0.0 \
    FEEDD_API__PORT=8000

VOLUME ["/data"]
USER 10001
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 CMD ["python", "-m", "api.healthcheck"]
CMD ["feedd", "run"]
