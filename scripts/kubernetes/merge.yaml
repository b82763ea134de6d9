# The merge after scripts/kubernetes/generate.yaml completed: joins the 16 shards
# into /data/paper and validates it (equal, byte for byte, to one unsharded run).
apiVersion: batch/v1
kind: Job
metadata:
  name: bricklay-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: ghcr.io/your-org/bricklay:latest
          command: ["/bin/sh", "-c"]
          args:
            - dataset-gen merge /data/paper /data/paper-shards/shard-*/ && dataset-gen validate /data/paper
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: bricklay-data }
