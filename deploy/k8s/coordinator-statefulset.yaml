# The coordinator: one replica with a persistent volume for its sled state and outputs, so a
# rescheduled pod (same name shearfarm-coordinator-0, same volume) resumes the campaign.
# Probes are native gRPC probes on grpc.health.v1.Health (Kubernetes >= 1.27).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: shearfarm-coordinator
  namespace: shearfarm
  labels:
    app.kubernetes.io/name: shearfarm-coordinator
    app.kubernetes.io/part-of: shearfarm
spec:
  replicas: 1
  serviceName: shearfarm-coordinator
  podManagementPolicy: OrderedReady
  selector:
    matchLabels:
      app.kubernetes.io/name: shearfarm-coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: shearfarm-coordinator
        app.kubernetes.io/part-of: shearfarm
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: NOT_SERVING, in-flight uploads finish, sled is flushed; then SIGKILL.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: coordinator
          image: shearfarm
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is tini; args name the program.
          args:
            - shearfarm-coordinator
            - serve
            - --campaign
            - /etc/shearfarm/campaign/campaign.toml
            - --state
            - /var/lib/shearfarm/state
            - --out
            - /var/lib/shearfarm/out
            - --listen
            - 0.0.0.0:50051
            - --metrics-listen
            - 0.0.0.0:9090
            - --token-file
            - /etc/shearfarm/token/token
            - --log-json
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 8Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: state
              mountPath: /var/lib/shearfarm
            - name: campaign
              mountPath: /etc/shearfarm/campaign
              readOnly: true
            - name: token
              mountPath: /etc/shearfarm/token
              readOnly: true
      volumes:
        - name: campaign
          configMap:
            name: shearfarm-campaign
        - name: token
          secret:
            secretName: shearfarm-token
            defaultMode: 0400
  volumeClaimTemplates:
    - metadata:
        name: state
        labels:
          app.kubernetes.io/name: shearfarm-coordinator
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
