# TEMPLATE, never a real secret: the bearer token shared by the coordinator and the workers.
# Create the real one instead of applying this file with the placeholder:
#   kubectl -n shearfarm create secret generic shearfarm-token \
#     --from-literal=token="$(head -c 32 /dev/urandom | base64)"
# (kustomization.yaml lists this file so `kubectl apply -k` works out of the box for a trial;
# replace the placeholder or delete it from the kustomization for anything shared.)
apiVersion: v1
kind: Secret
metadata:
  name: shearfarm-token
  namespace: shearfarm
  labels:
    app.kubernetes.io/part-of: shearfarm
type: Opaque
stringData:
  token: REPLACE-WITH-A-RANDOM-TOKEN
