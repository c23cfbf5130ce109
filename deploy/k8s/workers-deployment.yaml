# Workers as a Deployment, for an open-ended farm (campaigns served one after another):
# `kubectl -n shearfarm scale deployment/shearfarm-worker --replicas=16`. Pods that exit are
# restarted, so these workers do not use --exit-when-idle: they idle while nothing is pending.
# Use either this or workers-job.yaml (kustomization.yaml lists the Job).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: shearfarm-worker
  namespace: shearfarm
  labels:
    app.kubernetes.io/name: shearfarm-worker
    app.kubernetes.io/part-of: shearfarm
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/name: shearfarm-worker
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 25%
      maxSurge: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: shearfarm-worker
        app.kubernetes.io/part-of: shearfarm
    spec:
      terminationGracePeriodSeconds: 90
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: shearfarm
          imagePullPolicy: IfNotPresent
          args:
            - shearfarm-worker
            - --coordinator
            - http://shearfarm-api:50051
            - --token-file
            - /etc/shearfarm/token/token
            - --drain-grace
            - "60"
            - --log-json
          resources:
            requests:
              cpu: "4"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: token
              mountPath: /etc/shearfarm/token
              readOnly: true
      volumes:
        - name: token
          secret:
            secretName: shearfarm-token
            defaultMode: 0400
