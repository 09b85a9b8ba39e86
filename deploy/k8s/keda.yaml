# Autoscale the workers on the length of the Redis list that is the Celery queue (ABSTAND_QUEUE).
# Needs KEDA (https://keda.sh) in the cluster. The address is the host of ABSTAND_BROKER_URL.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: abstand-worker
  labels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: worker}
spec:
  scaleTargetRef:
    name: abstand-worker
  minReplicaCount: 1
  maxReplicaCount: 10
  pollingInterval: 15
  # Long jobs: wait before scaling in (pods stopping wait for their job, terminationGracePeriodSeconds).
  cooldownPeriod: 300
  triggers:
    - type: redis
      metadata:
        address: redis:6379
        databaseIndex: "0"
        listName: abstand
        # One replica per 2 waiting jobs (each worker runs --concurrency 2).
        listLength: "2"
        activationListLength: "0"
