# Checkpoints: the trainer writes runs/racon/last.safetensors (atomically replaced); the
# controllers mount it read-only and hot-swap that file when their RACON_CONTROLLER_CHECKPOINT
# names it (by default they serve the model shipped in their image). Several nodes need a
# ReadWriteMany class (NFS, CephFS, EFS, Filestore...); on one node ReadWriteOnce works too.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: racon-checkpoints
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 5Gi
