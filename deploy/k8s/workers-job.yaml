# Workers as a work-queue Job ("fine parallel processing using a work queue"): `parallelism`
# pods, `completions` unset; each worker leases jobs until the coordinator reports the campaign
# finished, then exits 0, and the Job completes. Evicted or preempted pods (condition
# DisruptionTarget) are not counted against backoffLimit; exit code 2 (bad configuration)
# fails the Job at once. Scale with: kubectl -n shearfarm patch job shearfarm-workers
#   --type=merge -p '{"spec":{"parallelism":16}}'
apiVersion: batch/v1
kind: Job
metadata:
  name: shearfarm-workers
  namespace: shearfarm
  labels:
    app.kubernetes.io/name: shearfarm-worker
    app.kubernetes.io/part-of: shearfarm
spec:
  parallelism: 4
  backoffLimit: 20
  podFailurePolicy:
    rules:
      - action: FailJob
        onExitCodes:
          containerName: worker
          operator: In
          values: [2]
      - action: Ignore
        onPodConditions:
          - type: DisruptionTarget
  template:
    metadata:
      labels:
        app.kubernetes.io/name: shearfarm-worker
        app.kubernetes.io/part-of: shearfarm
    spec:
      restartPolicy: Never
      # SIGTERM: stop leasing, finish the current job within --drain-grace or hand it back.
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
          # Threads default to the CPUs the container may use (its CPU limit).
          args:
            - shearfarm-worker
            - --coordinator
            - http://shearfarm-api:50051
            - --token-file
            - /etc/shearfarm/token/token
            - --exit-when-idle
            - --drain-grace
            - "60"
            - --give-up-after
            - "900"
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
