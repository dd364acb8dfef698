# Voluntary disruptions (node drains, cluster upgrades) take one replica at
# a time; the other two keep serving, and a run on the drained replica is
# interrupted when its lease expires (docs/operations.md, "Scaling out").
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: action-priors
  labels:
    app.kubernetes.io/name: action-priors
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: action-priors
