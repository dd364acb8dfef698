# The ClusterIP Service is what clients use: the same name and ports as the
# sled setup's, so clients do not change when the store moves to PostgreSQL.
# kube-proxy balances connections, not calls, and a gRPC client keeps one
# connection: clients that should spread their calls over the replicas
# resolve the headless Service instead (dns:///action-priors-replicas:50051
# with round-robin balancing).
apiVersion: v1
kind: Service
metadata:
  name: action-priors
  labels:
    app.kubernetes.io/name: action-priors
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: action-priors
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
---
apiVersion: v1
kind: Service
metadata:
  name: action-priors-replicas
  labels:
    app.kubernetes.io/name: action-priors
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: action-priors
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
