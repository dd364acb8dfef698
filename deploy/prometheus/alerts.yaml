# Prometheus alerting rules for action-priors, over the metrics of
# docs/operations.md ("Metrics"). Load with `rule_files:` in prometheus.yml.
# Thresholds marked "tune" depend on the deployment.
groups:
  - name: action-priors
    rules:
      # Internal is a store failure, DataLoss a corrupt store, Unavailable a
      # server that cannot serve the call: a healthy server answers none.
      - alert: ActionPriorsServerFaults
        expr: |
          sum(rate(action_priors_calls_total{code=~"Internal|DataLoss|Unavailable"}[5m]))
            / sum(rate(action_priors_calls_total[5m])) > 0.01
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: More than 1% of calls end with a server fault
          description: >-
            Internal, DataLoss or Unavailable answers are {{ $value | humanizePercentage }}
            of calls. The call log events (code, error) say which store
            operation fails.
      - alert: ActionPriorsInternalErrors
        expr: sum by (service, method) (increase(action_priors_calls_total{code="Internal"}[10m])) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.method }} answered INTERNAL"
          description: >-
            {{ $labels.service }}/{{ $labels.method }} answered INTERNAL
            {{ $value }} times in 10 minutes.
      - alert: ActionPriorsDataLoss
        expr: sum(increase(action_priors_calls_total{code="DataLoss"}[5m])) > 0
        labels:
          severity: critical
        annotations:
          summary: The store reports corrupt records
          description: >-
            A call answered DATA_LOSS: restore the store from the last backup
            (docs/operations.md, "Backup and restore").
      # Tune: set the bound from the p99 your healthy deployment shows
      # (dashboard panel "Latency p50 and p99 by method").
      - alert: ActionPriorsSlowReads
        expr: |
          histogram_quantile(0.99,
            sum by (method, le) (rate(action_priors_call_duration_seconds_bucket{method=~"GetPriors|Explore"}[5m]))
          ) > 0.25
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.method }} p99 latency above 250 ms"
          description: "p99 of {{ $labels.method }} is {{ $value | humanizeDuration }}."
      - alert: ActionPriorsCallsRefusedByLimits
        expr: sum by (method) (rate(action_priors_calls_total{code="ResourceExhausted"}[5m])) > 0
        for: 15m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.method }} calls refused by a limit"
          description: >-
            RESOURCE_EXHAUSTED for 15 minutes; the call log's error names the
            flag to raise (rate limit, --max-sessions, request sizes).
      # Runs wait while nothing executes: every runner is stuck or gone.
      - alert: ActionPriorsRunsStuckInQueue
        expr: max(action_priors_runs_queued) > 0 and sum(action_priors_runs_running) == 0
        for: 15m
        labels:
          severity: warning
        annotations:
          summary: Learning runs are queued but none runs
          description: "{{ $value }} runs have waited 15 minutes with no run executing."
      # A replica stopped renewing the lease of a run it held: it died or
      # lost the database, and the run was recorded interrupted.
      - alert: ActionPriorsRunLeaseExpired
        expr: sum(increase(action_priors_run_lease_expiries_total[15m])) > 0
        labels:
          severity: warning
        annotations:
          summary: A replica lost a learning run's lease
          description: >-
            {{ $value }} runs were interrupted in 15 minutes because their
            replica stopped renewing the lease; restart them with StartRun.
      - alert: ActionPriorsRunsFailing
        expr: sum(increase(action_priors_runs_finished_total{outcome="failed"}[1h])) > 0
        labels:
          severity: warning
        annotations:
          summary: Learning runs failed
          description: "{{ $value }} runs failed in the last hour; the run ended log events give the error."
      - alert: ActionPriorsDown
        expr: absent(action_priors_store_domains)
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: No action-priors server exports metrics
          description: Prometheus has scraped no replica for 5 minutes.
      # Tune: the Deployment in deploy/kubernetes/postgres/ runs 3 replicas;
      # the PodDisruptionBudget allows one down.
      - alert: ActionPriorsReplicasMissing
        expr: count(action_priors_store_domains) < 2
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: Fewer than two replicas export metrics
          description: "Only {{ $value }} replica reports; one more failure stops the service."
      # Tune: 8 GiB is 80% of the StatefulSet's 10 Gi claim; for PostgreSQL
      # use the database's disk.
      - alert: ActionPriorsStoreNearlyFull
        expr: max(action_priors_store_bytes_on_disk) > 8 * 1024 * 1024 * 1024
        for: 30m
        labels:
          severity: warning
        annotations:
          summary: The store is above 8 GiB on disk
          description: "The store holds {{ $value | humanize1024 }}B; grow the disk."
