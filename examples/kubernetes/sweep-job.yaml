# The paper's sweep as a Kubernetes Indexed Job: 4 pods, pod i runs shard i+1 of 4. cogswarm reads
# its 0-based index from JOB_COMPLETION_INDEX (set by Kubernetes in Indexed mode); the number of
# shards is the Job's `completions`, which Kubernetes does not put in the environment, so it is
# given as --shard-count and must stay equal to `completions`. Every pod writes into the same
# volume (trial directories are disjoint and written atomically). Once the Job has completed:
#
#   kubectl apply -f examples/kubernetes/sweep-job.yaml
#   kubectl wait --for=condition=complete job/cogswarm-sweep --timeout=2h
#   kubectl apply -f examples/kubernetes/report-job.yaml
#
# The image is yours to build: any image with `cogswarm` on its PATH (cargo install --path
# orchestrator) and the sweep files under /sweeps.
apiVersion: batch/v1
kind: Job
metadata:
  name: cogswarm-sweep
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: sweep
          image: cogswarm:latest
          command:
            - cogswarm
            - sweep
            - /sweeps/paper.toml
            - --engine
            - inproc
            - --shard-count
            - "4"
            - --out
            - /results/sweep-paper
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: cogswarm-results
