# EXAMPLE ONLY: the shape of the Secret that deploy/kubernetes/postgres/
# reads the database URL from. Copy it, replace the placeholder URL with
# your database's, and apply the copy; never commit a real URL. Or, without
# a file:
#   kubectl create secret generic action-priors-database \
#     --from-literal=url='postgres://USER:PASSWORD@HOST:5432/DATABASE'
# Add connection parameters (sslmode, ...) as your database requires.
apiVersion: v1
kind: Secret
metadata:
  name: action-priors-database
  labels:
    app.kubernetes.io/name: action-priors
type: Opaque
stringData:
  url: postgres://action_priors:REPLACE-ME-PASSWORD@REPLACE-ME-HOST:5432/action_priors
