# The namespace of one shearfarm installation.
apiVersion: v1
kind: Namespace
metadata:
  name: shearfarm
  labels:
    app.kubernetes.io/part-of: shearfarm
