# The campaign file. Print a complete, commented one with
#   shearfarm-coordinator campaign --preset basic-0.02 --regions 480 --out /var/lib/shearfarm/out
# and paste it below (or: kubectl -n shearfarm create configmap shearfarm-campaign
# --from-file=campaign.toml --dry-run=client -o yaml). output.dir must be on the coordinator's
# volume (/var/lib/shearfarm); `serve --out` below sets it anyway.
apiVersion: v1
kind: ConfigMap
metadata:
  name: shearfarm-campaign
  namespace: shearfarm
  labels:
    app.kubernetes.io/part-of: shearfarm
data:
  campaign.toml: |
    name = "basic-0.02"
    seed = 1
    realisations = 4
    objects_per_region = 200

    [regions]
    count = 480
    centre = [9.5, -44.0]

    [[variants]]
    name = "basic-0.02"
    preset = "basic-0.02"

    [lease]
    ttl_s = 60.0
    heartbeat_s = 15.0
    max_attempts = 3
    max_worker_lost = 10
    restart_grace_s = 120.0

    [output]
    dir = "/var/lib/shearfarm/out"
    bootstrap_replicates = 200
    live_replicates = 50
