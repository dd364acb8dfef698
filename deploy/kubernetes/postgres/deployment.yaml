# Three interchangeable replicas over one PostgreSQL database
# (docs/operations.md, "Scaling out"): any replica answers any call, the
# database holds priors, policies and the runs queue. Replace the sled
# StatefulSet in ../ with this, never run both over one Service.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: action-priors
  labels:
    app.kubernetes.io/name: action-priors
spec:
  replicas: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: action-priors
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # Start the new replica before stopping an old one: capacity never
      # drops during an upgrade.
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: action-priors
    spec:
      # Acknowledged calls are durable, but a graceful stop also finishes
      # in-flight ones: give it the server's default grace and a margin.
      terminationGracePeriodSeconds: 40
      # One replica per node where possible, so a node failure takes one.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: action-priors
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: action-priors
          image: action-priors:0.1.0
          # No --data-dir: the store is the database named by
          # ACTION_PRIORS_DATABASE_URL below.
          args:
            - serve
            - --listen=0.0.0.0:50051
            - --log-format=json
            - --shutdown-grace-secs=30
            # Sessions' learners together, well inside the memory limit below.
            - --max-session-memory-mib=256
            - --tokens-file=/etc/action-priors/tokens.toml
            - --metrics-listen=0.0.0.0:9090
          env:
            # From the Secret, never in args: the URL holds the password.
            # deploy/config/database-secret.example.yaml shows its shape.
            - name: ACTION_PRIORS_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: action-priors-database
                  key: url
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9090
          # Kubernetes' native gRPC probes call grpc.health.v1.Health/Check.
          # startupProbe covers connecting to the database and applying the
          # schema migrations (replicas starting together wait on one lock).
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 24
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 2
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              cpu: "2"
              # Sessions' Q tables and running learning runs live here; the
              # store does not.
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tokens
              mountPath: /etc/action-priors
              readOnly: true
      volumes:
        # kubectl create secret generic action-priors-tokens \
        #   --from-file=tokens.toml=deploy/config/tokens.example.toml
        - name: tokens
          secret:
            secretName: action-priors-tokens
            defaultMode: 0440
