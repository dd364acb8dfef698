# The headless Service gives the StatefulSet's pod its stable DNS name; the
# ClusterIP Service is what clients use.
apiVersion: v1
kind: Service
metadata:
  name: action-priors-headless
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
---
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
