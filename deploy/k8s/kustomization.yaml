# kubectl apply -k deploy/k8s   (docs/deploy.md). Images: build them from services/*/Dockerfile,
# push them where the cluster pulls from, and point `images` below at them.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: racon
labels:
  - pairs:
      app.kubernetes.io/part-of: racon
resources:
  - namespace.yaml
  - storage.yaml
  - redis.yaml
  - retriever.yaml
  - controller.yaml
  - trainer.yaml
  - viewer.yaml
images:
  - name: racon-retriever
    newTag: 0.1.0
  - name: racon-controller
    newTag: 0.1.0
  - name: racon-trainer
    newTag: 0.1.0
  - name: racon-viewer
    newTag: 0.1.0
