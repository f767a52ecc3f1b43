# Checkpoints: the trainer writes runs/racon/last.safetensors (atomically replaced), the
# controllers read and hot-swap it. Several nodes need a ReadWriteMany class (NFS, CephFS,
# EFS, Filestore...); on one node ReadWriteOnce works too.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: racon-checkpoints
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 5Gi
