# Scrapes nodswarm monitors. Start a run with `nodswarm run --http 127.0.0.1:9464` (or a
# monitor with `nodswarm monitor --http HOST:9464`), then:
#   prometheus --config.file=deploy/prometheus/prometheus.yml
# and open deploy/grafana/nodswarm.json in Grafana with this Prometheus as its data source.
global:
  scrape_interval: 1s      # the monitor updates its values 10 times a second
  scrape_timeout: 1s
  evaluation_interval: 5s

scrape_configs:
  - job_name: nodswarm
    static_configs:
      - targets: ["127.0.0.1:9464"]   # one entry per monitor (HOST:PORT of --http)
