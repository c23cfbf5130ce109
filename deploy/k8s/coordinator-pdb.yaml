# Voluntary disruptions (node drains) must not evict the single coordinator mid-campaign; drain
# after the campaign finished, or delete the pod yourself (it resumes from its volume).
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: shearfarm-coordinator
  namespace: shearfarm
  labels:
    app.kubernetes.io/part-of: shearfarm
spec:
  maxUnavailable: 0
  selector:
    matchLabels:
      app.kubernetes.io/name: shearfarm-coordinator
