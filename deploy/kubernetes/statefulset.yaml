# One replica: the store is an embedded database owned by one process
# (docs/operations.md). The PersistentVolumeClaim keeps it across restarts
# and rescheduling.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: action-priors
  labels:
    app.kubernetes.io/name: action-priors
spec:
  serviceName: action-priors-headless
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: action-priors
  template:
    metadata:
      labels:
        app.kubernetes.io/name: action-priors
    spec:
      # Acknowledged calls are durable, but a graceful stop also finishes
      # in-flight ones: give it the server's default grace and a margin.
      terminationGracePeriodSeconds: 40
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Makes the volume writable by the image's user.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: action-priors
          image: action-priors:0.1.0
          args:
            - serve
            - --listen=0.0.0.0:50051
            - --data-dir=/var/lib/action-priors
            - --log-format=json
            - --shutdown-grace-secs=30
            # Sessions' learners together, well inside the memory limit below.
            - --max-session-memory-mib=256
            - --tokens-file=/etc/action-priors/tokens.toml
            - --metrics-listen=0.0.0.0:9090
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9090
          # Kubernetes' native gRPC probes call grpc.health.v1.Health/Check.
          # Opening a large store folds its evidence first: startupProbe
          # gives it up to five minutes before liveness applies.
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 60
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
              # Evidence is held in memory: size this to the store.
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/action-priors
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
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
