# The report of the sweep that examples/kubernetes/sweep-job.yaml ran, once that Job completed.
apiVersion: batch/v1
kind: Job
metadata:
  name: cogswarm-report
spec:
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: report
          image: cogswarm:latest
          command: [cogswarm, report, /results/sweep-paper]
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: cogswarm-results
