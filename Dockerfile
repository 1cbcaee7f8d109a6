# riskpricing: the pricing service. Migrations run at start-up (with a lock on PostgreSQL),
# then uvicorn serves app.main:app on port 8000.
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY models ./models
COPY app ./app
COPY migrations ./migrations
RUN pip install --no-cache-dir --prefix=/install .

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    RISKPRICING_DATABASE_URL=sqlite:////data/riskpricing.db
COPY --from=build /install /usr/local
RUN useradd --system --uid 10001 --home-dir /data --create-home riskpricing
USER 10001
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=3s --start-period=30s \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
CMD ["riskpricing", "serve", "--host", "0.0.0.0", "--port", "8000"]
