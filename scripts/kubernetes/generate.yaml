# Sharded generation as a Kubernetes Indexed Job, then the merge: the flow of
# scripts/slurm/ on a cluster without Slurm. (Not run by the project's tests:
# there is no Kubernetes here; the same binary and flags run under Slurm in
# scripts/test-slurm.sh.)
#
#   kubectl apply -f scripts/kubernetes/generate.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/bricklay-generate
#   kubectl apply -f scripts/kubernetes/merge.yaml
#
# Each pod gets JOB_COMPLETION_INDEX from Kubernetes; `--shard auto` takes the
# shard count from --shard-count, which must equal `completions`. A pod that is
# evicted or fails is restarted with the same index (backoffLimitPerIndex) and
# resumes its folder with --resume, which gives the same bytes.
# Replace the image with one that holds the dataset-gen binary, and the claim
# with a ReadWriteMany volume that every pod can write.
apiVersion: batch/v1
kind: Job
metadata:
  name: bricklay-generate
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: generate
          image: ghcr.io/your-org/bricklay:latest
          resources:
            requests: { cpu: "1", memory: 2Gi }
          command: ["/bin/sh", "-c"]
          args:
            - |
              set -e
              out=/data/paper-shards/shard-$JOB_COMPLETION_INDEX
              resume=""
              [ -d "$out" ] && [ -n "$(ls -A "$out")" ] && resume=--resume
              exec dataset-gen generate --preset paper --shard auto --shard-count 16 --jobs 1 --out "$out" $resume
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: bricklay-data }
