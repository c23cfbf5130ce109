# kubectl apply -k deploy/k8s   (set the image below; replace the token placeholder first)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: shearfarm
resources:
  - namespace.yaml
  - configmap.yaml
  - secret.example.yaml
  - coordinator-services.yaml
  - coordinator-statefulset.yaml
  - coordinator-pdb.yaml
  - workers-job.yaml
  # For an open-ended farm use the Deployment instead of the Job:
  # - workers-deployment.yaml
images:
  - name: shearfarm
    newName: registry.example.org/shearfarm
    newTag: 0.1.0
